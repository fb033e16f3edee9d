"""What every bench JSON carries besides its own numbers, so runs on different days compare:

* ``machine_ref_us``: a fixed pure-Python workload (``sum(range(1000))``) and a fixed numpy workload
  (a 3×3 solve and a 64-element dot, as the cycle's shapes are), timed in the same run; divide a
  bench's times by them to compare across days (``haptics bench offline --compare``);
* ``stages_us``: the cost of each stage of one 1 kHz host cycle, on the same state a ControlStep
  sees (S4 at 14 bits, the default estimator, its controller and the linear brake map): velocity
  filter, forward kinematics, model terms, estimator, controller, brake map, and the bus I/O of one
  cycle (encode and send a BRAKE_CMD, receive and decode an ENCODER frame on an in-process
  virtual bus). Medians and p99 of ``samples`` cycles.
"""

from __future__ import annotations

import statistics
import time
import timeit

import numpy as np

#: the estimator whose cycle ``stages_us`` times (the daemon's default)
STAGE_ESTIMATOR = "jkf_brake"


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


def stages_us(samples: int = 2000, estimator: str = STAGE_ESTIMATOR) -> dict[str, dict[str, float]]:
    """Per-stage cost of one host cycle (module docstring); each stage timed on its own."""
    import can

    from driver import protocol as p
    from estimator import mat3
    from estimator.assembly import build_step
    from estimator.control_step import Measurement
    from estimator.scenario import paper_scenarios
    from estimator.sensing import Sensing
    from firmware_sim.offline import encoder_reading, run_scenario, scenario_params

    scn = paper_scenarios()[4].with_(duration=max(0.3, (samples + 2) * 1e-3))
    sensing = Sensing("encoder_kalman", 14)
    truth = run_scenario(scn, "momentum")  # a realistic braked trajectory to replay
    read = encoder_reading(sensing)
    thetas = [read(tuple(th)) for th in truth.theta]
    params = scenario_params(scn)
    step = build_step(params, estimator, dt=scn.dt, bits=14, velocity=sensing.velocity_filter(scn.dt),
                      controlled=True)
    vel_filter = sensing.velocity_filter(scn.dt)  # the paper observers' filter (the estimator has its own)
    clock = time.perf_counter_ns
    cost: dict[str, list[int]] = {k: [] for k in ("velocity_filter", "fk", "model", "estimator",
                                                   "controller", "brake_map", "bus_io", "control_step")}
    st = step.initial_state(Measurement(0.0, thetas[0]), scn.start)
    vst = vel_filter.init(thetas[0])
    dev, host = (can.Bus(interface="virtual", channel="stages-ref"),
                 can.Bus(interface="virtual", channel="stages-ref"))
    cmd_msg = can.Message(arbitration_id=p.NodeIds().brake_cmd, is_extended_id=False, data=bytes(8))
    try:
        for k in range(1, min(samples + 1, len(thetas))):
            meas = Measurement(k * scn.dt, thetas[k])
            t0 = clock()
            vst, _ = vel_filter.step(vst, meas.theta, scn.dt)
            t1 = clock()
            x, J = step.kin.fk_flat(meas.theta, st.x)
            t2 = clock()
            qd = step.observer.rate(st.obs) if step.joint_state else st.xdot
            terms = step.dyn.terms(meas.theta, qd, x, J)
            t3 = clock()
            obs, tau_hat = step.observer.step(st.obs, terms, st.tau_applied, scn.dt)
            t4 = clock()
            F_hat = mat3.matTvec(J, tau_hat)
            tau_cmd, _ = step._control(terms, x, st.xdot, meas.t, F_hat, tau_hat, (0.0, 0.0, 0.1))
            t5 = clock()
            step.brake_map.step(st.brake, tuple(abs(t) for t in tau_cmd))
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
            st, _, _ = step.step(st, meas, (0.0, 0.0, 0.1))
            t8 = clock()
            for key, a, b in (("velocity_filter", t0, t1), ("fk", t1, t2), ("model", t2, t3),
                              ("estimator", t3, t4), ("controller", t4, t5), ("brake_map", t5, t6),
                              ("bus_io", t6, t7), ("control_step", t7, t8)):
                cost[key].append(b - a)
    finally:
        dev.shutdown()
        host.shutdown()
    out = {k: _pcts(v) for k, v in cost.items() if v}
    out["estimator_name"] = estimator  # type: ignore[assignment]
    return out
