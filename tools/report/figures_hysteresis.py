"""Figure like the paper's Fig. 3(b): the simulated particle brake's torque–current hysteresis loop.

(a) torque vs coil current: the major loop (0 → I_max → 0), three minor loops inside it and the
host's ideal linear map; (b) the relative torque error of the linear map along the major loop's
ascending and descending branches, which is largest at low torque.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimator.hysteresis import ramp_path
from estimator.params import PAPER, DeviceParams
from firmware_sim.brake import BrakeConfig, ParticleBrake


def loop_data(params: DeviceParams = PAPER, config: BrakeConfig | None = None,
              rate: float = 0.1, dt: float = 1e-3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Quasi-static (slow ramp) current/torque records of the loops: name -> (I [A], T [N·m])."""
    brake = ParticleBrake(params, config=config)
    imax = params.brake_max_current
    # name -> (history that sets the state, the part that is drawn), in units of I_max
    paths = {
        "major loop": ([0.0], [0.0, 1.0, 0.0]),
        "minor 0.2–0.5": ([0.0, 1.0, 0.2], [0.2, 0.5, 0.2]),
        "minor 0.4–0.8": ([0.0, 0.8, 0.4], [0.4, 0.8, 0.4]),
        "minor 0.6–0.9": ([0.0, 1.0, 0.6], [0.6, 0.9, 0.6]),
    }
    out = {}
    for name, (history, drawn) in paths.items():
        brake.reset()
        brake.run(ramp_path(np.asarray(history) * imax, rate * imax, dt, hold=1), dt)
        cmd = ramp_path(np.asarray(drawn) * imax, rate * imax, dt, hold=1)
        cur = np.empty_like(cmd)
        tq = np.empty_like(cmd)
        for k, c in enumerate(cmd):
            tq[k] = brake.step((c, c, c), dt)[0]
            cur[k] = brake.coil_current[0]
        out[name] = (cur, tq)
    return out


def plot_hysteresis_loop(path: str | Path, params: DeviceParams = PAPER,
                         config: BrakeConfig | None = None) -> Path:
    """Write the Fig. 3(b)-like PNG to ``path`` and return it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = loop_data(params, config)
    imax, tmax = params.brake_max_current, params.brake_max_torque
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6))
    for name, (i, t) in data.items():
        style = dict(lw=2.0, color="k") if name == "major loop" else dict(lw=1.2)
        ax.plot(i, t, label=name, **style)
    ax.plot([0, imax], [0, tmax], "--", color="0.5", label="host linear map")
    ax.set_xlabel("coil current I [A]")
    ax.set_ylabel("brake torque T [N·m]")
    ax.set_title("(a) particle-brake hysteresis (Preisach)")
    ax.set_xlim(0, imax)
    ax.set_ylim(0, tmax * 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)

    i, t = data["major loop"]
    top = int(np.argmax(i))
    lin = tmax * i / imax
    for sl, lab in ((slice(0, top), "ascending"), (slice(top, None), "descending")):
        ll, tt = lin[sl], t[sl]
        ok = ll > 0.02 * tmax
        bx.plot(ll[ok], 100.0 * (tt[ok] - ll[ok]) / ll[ok], label=lab)
    bx.axhline(0.0, color="0.5", lw=0.8)
    bx.set_xlabel("commanded torque (linear map) [N·m]")
    bx.set_ylabel("torque error (T − T_cmd)/T_cmd [%]")
    bx.set_title("(b) relative error of the linear map, major loop")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    import sys

    print(plot_hysteresis_loop(sys.argv[1] if len(sys.argv) > 1 else "hysteresis_loop.png"))
