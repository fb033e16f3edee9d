"""Host brake maps: linear map, Preisach identification (NNLS) and the compensating inverse."""

import subprocess
import sys

import numpy as np
import pytest

from estimator import hysteresis as hy
from estimator import preisach as pr
from estimator.params import PAPER
from firmware_sim.brake import BrakeConfig, ParticleBrake

DT = 1e-3
IMAX, TMAX = PAPER.brake_max_current, PAPER.brake_max_torque


def test_linear_map():
    m = hy.LinearBrakeMap(PAPER)
    assert m.init() == (0.0, 0.0, 0.0)
    st, cur = m.step(m.init(), (0.0, -0.1, 2 * TMAX))
    assert m.torque(st) == pytest.approx((0.0, 0.1, TMAX))  # the torque the host expects
    assert cur == pytest.approx((0.0, 0.1 / TMAX * IMAX, IMAX))  # |τ|, clipped at τ_max
    assert m((0.05, 0.05, 0.05)) == pytest.approx((0.05 * IMAX / TMAX,) * 3)


def test_host_does_not_import_the_simulator():
    code = ("import sys, estimator.hysteresis; "
            "sys.exit(any(k.startswith('firmware_sim') for k in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_nnls_recovers_an_exact_preisach_model():
    # data from a Preisach model on the host's own grid: the FORC sweep identifies it exactly
    n = 12
    rng = np.random.default_rng(0)
    mu = np.tril(rng.random((n, n))) * 0.01
    truth = pr.Preisach(mu, offset=0.003)
    i_fit = hy.sweep_forc(IMAX, levels=n, rate=2.0)
    i_val = hy.sweep_validation(IMAX, rate=2.0, seed=3)
    y_fit = truth.simulate(i_fit / IMAX)[1][:, 0]
    y_val = truth.simulate(i_val / IMAX)[1][:, 0]
    model = hy.identify_preisach(i_fit, y_fit, n=n, i_max=IMAX)
    assert model.fit_rms < 1e-10
    err = hy.identification_error(model, i_val, y_val, TMAX)
    assert err["max_Nm"] < 1e-9
    assert model.offset == pytest.approx(0.003, abs=1e-9)


def test_identify_rejects_bad_sweeps():
    with pytest.raises(ValueError, match="zero"):
        hy.identify_preisach(np.full(100, 0.3), np.zeros(100), n=10, i_max=IMAX)
    with pytest.raises(ValueError, match="equal length"):
        hy.identify_preisach(np.zeros(10), np.zeros(9), n=10)
    with pytest.raises(ValueError, match="finite"):
        hy.identify_preisach(np.full(10, np.nan), np.zeros(10), n=10)


@pytest.fixture(scope="module")
def identified():
    """The host's identification run on the emulated brake (default truth, τ_L = 20 ms)."""
    brake = ParticleBrake(PAPER)
    rec = {}
    for name, cur in (("fit", hy.sweep_forc(IMAX, levels=24)), ("val", hy.sweep_validation(IMAX)),
                      ("steps", hy.sweep_steps(IMAX))):
        brake.reset()
        rec[name] = (cur, brake.run(cur, DT)[:, 0])
    m0 = hy.identify_preisach(*rec["fit"], n=24, i_max=IMAX)
    tau = hy.identify_coil_tau(m0, *rec["steps"], dt=DT)
    m1 = hy.identify_preisach(*rec["fit"], n=24, i_max=IMAX, coil_tau=tau, dt=DT)
    return {"m0": m0, "m1": m1, "tau": tau, "rec": rec, "brake": brake}


def test_identification_error_on_validation_sweep(identified):
    for key in ("m0", "m1"):
        err = hy.identification_error(identified[key], *identified["rec"]["val"], TMAX)
        print(f"{key}: validation RMS {err['rms_Nm'] * 1e3:.2f} mN·m ({err['rms_pct']:.2f} %), "
              f"max {err['max_Nm'] * 1e3:.2f} mN·m ({err['max_pct']:.2f} %)")
        assert err["rms_pct"] < 2.5
        assert err["max_pct"] < 8.0
    # the model is a real hysteresis model, not the linear map (which is far worse)
    i_val, t_val = identified["rec"]["val"]
    lin = np.sqrt(np.mean((TMAX * i_val / IMAX - t_val) ** 2))
    assert lin > 5 * err["rms_Nm"]


def test_coil_tau_identified(identified):
    truth = BrakeConfig().coil_tau
    print(f"identified coil τ {identified['tau'] * 1e3:.1f} ms (truth {truth * 1e3:.1f} ms)")
    assert identified["tau"] == pytest.approx(truth, rel=0.25)


def track(brake, mapper, desired):
    brake.reset()
    st = mapper.init()
    out = np.empty((desired.size, 3))
    for k, d in enumerate(desired):
        st, cur = mapper.step(st, (d, -d, d))
        out[k] = brake.step(cur, DT)
    return out


def test_compensation_tracks_better_than_linear_map(identified):
    t = np.arange(0.0, 5.0, DT)
    d = 0.02 + 0.045 * (1 + np.sin(2 * np.pi * 0.5 * t)) + 0.03 * (1 + np.sin(2 * np.pi * 1.3 * t + 1))
    desired = np.repeat(d[:, None], 3, axis=1)
    brake = identified["brake"]
    res = {}
    for name, mapper in (("linear", hy.LinearBrakeMap(PAPER)), ("comp", identified["m0"].compensator(DT)),
                         ("comp+lag", identified["m1"].with_coil_tau(identified["tau"]).compensator(DT))):
        e = (track(brake, mapper, d) - desired)[500:]  # after the first reversal settles
        res[name] = (float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e))))
        print(f"{name}: RMS {res[name][0] * 1e3:.2f} mN·m, max {res[name][1] * 1e3:.2f} mN·m")
    assert res["comp"][0] < 0.4 * res["linear"][0]
    assert res["comp+lag"][0] < 0.2 * res["linear"][0]
    assert res["comp+lag"][1] < 0.3 * res["linear"][1]


def test_compensator_limits(identified):
    comp = identified["m1"].with_coil_tau(0.02).compensator(DT)
    st = comp.init()
    st, cur = comp.step(st, (0.0, 10.0, -10.0))
    assert cur == (0.0, IMAX, IMAX)  # saturates; |τ| used
    for _ in range(200):
        st, cur = comp.step(st, (0.0, 10.0, 0.1))
    assert cur[0] == 0.0 and cur[1] == IMAX and 0.0 < cur[2] < IMAX
    assert all(0.0 <= i <= IMAX for i in st[1])


def test_calibrate_on_an_ideal_brake_finds_the_linear_map():
    # a lag-free, drag-free linear brake: the identified model is the line within one grid step
    n = 20
    model, rep = hy.calibrate(ParticleBrake.ideal(PAPER), PAPER, n=n, rate=1.0)
    assert rep["coil_tau_s"] < 2e-3
    assert rep["validation_max_pct"] < 100.0 / n + 0.5
    i = np.linspace(0, IMAX, 500)
    np.testing.assert_allclose(model.predict(i), TMAX * i / IMAX, atol=TMAX / n)


def test_calibration_measures_the_drag_instead_of_fitting_it():
    from firmware_sim.brake import BrakeConfig, ParticleBrake

    brake = ParticleBrake(PAPER, hysteresis=True)
    model, rep = hy.calibrate(brake, PAPER, n=12, lag=False)
    truth = BrakeConfig().drag_torque  # only to check: the host reads it from its measurement
    assert model.offset == pytest.approx(truth, rel=1e-6)
    assert rep["drag_Nm"] == model.offset
