"""What every bench JSON carries besides its own numbers, so runs on different days compare:

* ``machine_ref_us``: a fixed pure-Python workload (``sum(range(1000))``) and a fixed numpy workload
  (a 3×3 solve and a 64-element dot, as the cycle's shapes are), timed in the same run; divide a
  bench's times by them to compare across days (``haptics bench offline --compare``);
* ``stages_us``: the cost of each stage of one 1 kHz host cycle, on the same state a ControlStep
  sees (S4 at 14 bits, the default estimator, its controller and the linear brake map). Forward
  kinematics, model terms, estimator and controller are the compiled cycle's kernels
  (``estimator.compiled_cycle``), each timed over ``REPEAT`` calls in a compiled loop and divided, so
  that a Python call's dispatch, which they do not pay inside the cycle, is not counted; the
  velocity filter (the paper observers' Kalman filter) and the brake map are the Python stages';
  ``bus_io`` is one cycle's bus work (encode and send a BRAKE_CMD, receive and decode an ENCODER
  frame on an in-process virtual bus); ``control_step`` the whole compiled step and
  ``control_step_python`` the same cycle through the Python stages (``compiled=False``). Medians and
  p99 of ``samples`` cycles.
"""

from __future__ import annotations

import statistics
import time
import timeit

import numpy as np

#: the estimator whose cycle ``stages_us`` times (the daemon's default)
STAGE_ESTIMATOR = "auto"


def _median_us(fn, number: int, repeat: int) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def machine_ref_us(repeat: int = 7) -> dict[str, float]:
    """{"python": µs of sum(range(1000)), "numpy": µs of one small solve + dot} (medians)."""
    A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    b = np.array([1.0, 2.0, 3.0])
    v = np.linspace(0.0, 1.0, 64)

    def numpy_work() -> None:
        np.linalg.solve(A, b)
        v.dot(v)

    return {"python": round(_median_us(lambda: sum(range(1000)), 2000, repeat), 3),
            "numpy": round(_median_us(numpy_work, 2000, repeat), 3)}


def _pcts(ns: list[int]) -> dict[str, float]:
    s = sorted(ns)
    return {"p50": round(s[len(s) // 2] / 1e3, 2),
            "p99": round(s[min(len(s) - 1, int(0.99 * len(s)))] / 1e3, 2)}


#: calls of a compiled stage per timed sample: a call from Python costs a few µs to dispatch, which
#: the stage does not pay inside the compiled cycle
REPEAT = 20


def stages_us(samples: int = 2000, estimator: str = STAGE_ESTIMATOR) -> dict[str, dict[str, float]]:
    """Per-stage cost of one host cycle (module docstring); each stage timed on its own."""
    import can

    from driver import protocol as p
    from estimator import compiled_cycle as cc
    from estimator import mat3
    from estimator.assembly import build_step
    from estimator.control_step import ControlStep, Measurement
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from firmware_sim.offline import encoder_reading, run_scenario, scenario_params

    scn = paper_scenarios()[4].with_(duration=max(0.3, (samples + 2) * 1e-3))
    sensing = Sensing("encoder_kalman", 14)
    truth = run_scenario(scn, "momentum")  # a realistic braked trajectory to replay
    read = encoder_reading(sensing)
    thetas = [read(tuple(th)) for th in truth.theta]
    params = scenario_params(scn)
    step = build_step(params, estimator, dt=scn.dt, bits=14, controlled=True)
    if not step.compiled:
        raise ValueError(f"stages_us: {estimator!r} does not run the compiled cycle")
    ref = ControlStep(params, step.estimator, dt=scn.dt, controller=step.controller,
                      brake_map=step.brake_map, compiled=False)
    c = step._compiled
    imm = c.imm
    r, L = len(imm.modes), imm.L
    from tools.bench.stage_loops import control_n, fk_n, imm_n, terms_n

    vel_filter = sensing.velocity_filter(scn.dt)  # the paper observers' filter (the estimator has its own)
    clock = time.perf_counter_ns
    keys = ("velocity_filter", "fk", "model", "estimator", "controller", "brake_map", "bus_io",
            "control_step", "control_step_python")
    cost: dict[str, list[float]] = {k: [] for k in keys}
    F_d = (0.0, 0.0, 0.1)
    st = step.initial_state(Measurement(0.0, thetas[0]), scn.start)
    sr = ref.initial_state(Measurement(0.0, thetas[0]), scn.start)
    vst = vel_filter.init(thetas[0])
    dev, host = (can.Bus(interface="virtual", channel="stages-ref"),
                 can.Bus(interface="virtual", channel="stages-ref"))
    cmd_msg = can.Message(arbitration_id=p.NodeIds().brake_cmd, is_extended_id=False, data=bytes(8))
    n = REPEAT
    try:
        for k in range(1, min(samples + 1, len(thetas))):
            meas = Measurement(k * scn.dt, thetas[k])
            th = tuple(map(float, meas.theta))
            # this cycle's inputs, as the compiled cycle computes them
            b = st.buf
            xg = tuple((b[cc.X:cc.X + 3] + scn.dt * b[cc.XD:cc.XD + 3]).tolist())
            qd = tuple(b[cc.RATE:cc.RATE + 3].tolist())
            x, J = step.kin.fk_flat(th, xg)
            terms = step.dyn.terms(th, qd, x, J)
            age = b[cc.AGE:cc.AGE + r * L].astype(np.int64).reshape(r, L)
            ta = tuple(b[cc.TA:cc.TA + 6].tolist())
            tau_hat = st.obs.inner.tau if k > 1 else mat3.ZERO3
            fl = c.fp
            t0 = clock()
            vst, _ = vel_filter.step(vst, meas.theta, scn.dt)
            t1 = clock()
            fk_n(n, th, xg, c.G)
            t2 = clock()
            terms_n(n, th, qd, x, J, c.P, c.G)
            t3 = clock()
            imm_n(n, b[c.b0:c.ns], age, imm._meta, imm._fpar, imm._Q, imm._flags, th, terms.M, J, terms.Jinv,
                  terms.Cqd, terms.G, ta[:3], ta[3:], qd, scn.dt)
            t4 = clock()
            control_n(n, qd, J, terms.M, terms.Cqd, terms.G, tau_hat, F_d, mat3.IDENTITY, fl[cc.F_TMAX],
                      fl[cc.F_EPS], fl[cc.F_ACC])
            t5 = clock()
            ref.brake_map.step(sr.brake, tuple(abs(t) for t in tau_hat))
            t6 = clock()
            cmd_msg.data = bytearray(p.encode_brake_cmd(p.BrakeCommand((0.1, 0.2, 0.0), k & 0xFF)))
            host.send(cmd_msg)
            dev.send(can.Message(arbitration_id=p.NodeIds().encoder, is_extended_id=False,
                                 data=p.encode_encoder(p.EncoderSample((k, -k, 2 * k), k & 0xFF, 0))))
            m = host.recv(0.1)
            if m is not None:
                p.decode_angles(p.decode_encoder(bytes(m.data)).counts, 14)
            dev.recv(0.0)
            t7 = clock()
            st, _, _ = step.step(st, meas, F_d)
            t8 = clock()
            sr, _, _ = ref.step(sr, meas, F_d)
            t9 = clock()
            for key, a, z, per in (("velocity_filter", t0, t1, 1), ("fk", t1, t2, n), ("model", t2, t3, n),
                                   ("estimator", t3, t4, n), ("controller", t4, t5, n),
                                   ("brake_map", t5, t6, 1), ("bus_io", t6, t7, 1),
                                   ("control_step", t7, t8, 1), ("control_step_python", t8, t9, 1)):
                cost[key].append((z - a) / per)
    finally:
        dev.shutdown()
        host.shutdown()
    out = {k: _pcts(v) for k, v in cost.items() if v}
    out["estimator_name"] = estimator  # type: ignore[assignment]
    return out
