"""Device parameters of the paper's 3-DOF modified-Delta passive haptic device, in SI units.

Sources: Łącki & Rossa, Table 1 (link lengths, printed in mm) and Table 2 (masses, inertia,
damping). Unit choices that are not a plain prefix change:

* ``I_m`` is printed as "8.5 mm⁴", which is not a unit of inertia. We read it as 8.5 kg·mm²
  (= 8.5e-6 kg·m²): it keeps the table's millimetre unit, and a 8.5e-6 kg·m² rotor is a
  plausible small particle-brake rotor (it adds 13 % to I_a; the alternative 8.5 g·cm² would add
  1.3 %). It is a parameter, so either reading can be run.
* ``c_d`` is printed as "N s/m", but it multiplies the joint rate θ̇ in the joint-space model
  (C = c_d I + …), so it is a rotary viscous coefficient: 0.01 N·m·s/rad.
* Link lengths follow libnifalcon's sign convention for the leg offsets (``s`` and ``f`` negative),
  which with leg angles {105°, −15°, −135°} puts the workspace centre at x = (0, 0, 0.110) m.
  ``g_link`` (27.9 mm) is not used by the Falcon inverse kinematics; it is kept for completeness.

Defaults that the paper does not give (documented, configurable):

* ``brake_max_torque`` 0.25 N·m: a small particle brake (Placid B2-class, ≈ 2 lb·in), enough to
  render the paper's largest desired force (≈ 5 N) through J⁻ᵀ ≈ 0.03 m/rad.
* ``brake_max_current`` 0.5 A: coil current at which the brake gives ``brake_max_torque`` (the
  host's ideal linear map is τ = brake_max_torque · I / brake_max_current).
* ``encoder_bits`` 14 (16384 counts per revolution).
* ``gravity`` (0, 0, 9.81) m/s² in world coordinates: the paper's G(θ) signs correspond to the
  device z axis pointing along gravity. Scenarios switch it off, as the paper does.
* ``encoder_offsets`` (0, 0, 0) rad: what each encoder reads with its joint at θ = 0; the host
  subtracts them from the decoded angles.

A device of one's own is described by a device file (``estimator/device_file.py``, docs/devices.md),
which sets these fields. The lumped model (``estimator.dynamics``) depends on the bodies only
through I_a, m and the arm's gravity moment, so those are all an identification can measure: a
device file may give them directly (``I_a_lumped``, ``m_lumped``, ``arm_moment_lumped``), and they
then replace the values computed from I_m, m_a, m_b and m_c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class DeviceParams:
    # Table 1, link lengths [m] (libnifalcon signs for s and f)
    a: float = 0.0600
    b: float = 0.1025
    c: float = 0.0144
    d: float = 0.0130
    e: float = 0.0130
    f: float = -0.0250
    g_link: float = 0.0279
    r: float = 0.0366
    s: float = -0.0272
    # Leg angles φ_i [rad] (Falcon: 90°, −30°, −150° plus the 15° desk offset)
    leg_angles: tuple[float, float, float] = (
        math.radians(105.0),
        math.radians(-15.0),
        math.radians(-135.0),
    )
    # Table 2, physical characteristics
    I_m: float = 8.5e-6  # brake rotor inertia [kg·m²] (see module docstring)
    m_a: float = 6.8e-3  # link a [kg]
    m_b: float = 16.0e-3  # equivalent mass of link b [kg]
    m_c: float = 10.0e-3  # end effector [kg]
    c_d: float = 0.01  # brake viscous damping [N·m·s/rad]
    # Defaults not in the paper
    brake_max_torque: float = 0.25  # [N·m]
    brake_max_current: float = 0.5  # [A]
    encoder_bits: int = 14
    gravity: tuple[float, float, float] = field(default=(0.0, 0.0, 9.81))  # [m/s²], world frame
    #: what each encoder reads with its joint at θ = 0 [rad]; the host subtracts it
    encoder_offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # lumped values measured on a device (``haptics identify``); None: computed from the bodies
    I_a_lumped: float | None = None  # [kg·m²]
    m_lumped: float | None = None  # [kg]
    arm_moment_lumped: float | None = None  # [kg·m]

    @property
    def I_a(self) -> float:
        """Lumped arm inertia about the actuated joint, I_a = I_m + m_a a²/3 + m_b a² [kg·m²]
        (or the measured ``I_a_lumped``)."""
        if self.I_a_lumped is not None:
            return self.I_a_lumped
        return self.I_m + self.m_a * self.a**2 / 3.0 + self.m_b * self.a**2

    @property
    def m(self) -> float:
        """Lumped platform mass m = 3 m_b + m_c [kg] (or the measured ``m_lumped``)."""
        if self.m_lumped is not None:
            return self.m_lumped
        return 3.0 * self.m_b + self.m_c

    @property
    def arm_gravity_moment(self) -> float:
        """a (m_a/2 + m_b) [kg·m], the arm term of G(θ) per unit gravity (or the measured
        ``arm_moment_lumped``)."""
        if self.arm_moment_lumped is not None:
            return self.arm_moment_lumped
        return self.a * (self.m_a / 2.0 + self.m_b)

    def without_gravity(self) -> DeviceParams:
        return replace(self, gravity=(0.0, 0.0, 0.0))


PAPER = DeviceParams()
#: Workspace centre used as the home pose [m].
HOME = (0.0, 0.0, 0.110)
