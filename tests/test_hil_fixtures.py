"""The HIL plugin's fixtures and device: marker, lockstep client, zero currents at teardown, the hub
transport (emulator in another process), the SocketCAN skip and the argument checks."""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pytest

from estimator.mat3 import ZERO3
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from firmware_sim.encoder_node import quantise
from tools.hil.device import DEFAULT_SENSING, HilDevice, HilOptions, HilUnavailable, socketcan_unavailable

pytest_plugins = ["pytester"]

LSB14 = 2 * math.pi / (1 << 14)


@pytest.mark.hil_scenario(2)
def test_the_marker_s_scenario_client_and_emulator_are_one_lockstep_device(hil_client, hil_emulator) -> None:
    assert hil_emulator.scenario.id == 2 and hil_emulator.clock.name == "lockstep"
    n = 200
    seen = []
    for i in range(n):
        assert hil_client.wait_encoder(5.0)
        assert hil_client.k == i and hil_client.delta == (0 if i == 0 else 1)  # every sample, in order
        seen.append(hil_client.theta)
        hil_client.send_brake(ZERO3)
    # the device waited for each command: it has computed exactly the samples the host answered
    assert hil_emulator.clock.stats.timeouts == 0
    truth = hil_emulator.truth()["theta"][: n - 1]
    # the host decode vs the encoder rule: floor((θ + offset)/LSB), half a count added back, so the
    # host reads θ + offset within half a count (the offsets are unknown to the host)
    off = np.array(DEFAULT_SENSING.offsets_rad)
    err = np.array(seen[: n - 1]) - truth - off
    assert np.max(np.abs(err)) <= LSB14 / 2 + 1e-12
    # independent of the decode: the register values of the true angles give the same samples
    q = np.array([[quantise(th, 14, o) for th, o in zip(row, off, strict=True)] for row in truth])
    np.testing.assert_allclose(np.array(seen[: n - 1]), (q + 0.5) * LSB14 - 2 * math.pi * (q >= 1 << 13),
                               atol=1e-12)


@pytest.mark.hil_scenario(1, lockstep=False)
def test_marker_keywords_reach_the_device_real_time_streams_on(hil_device) -> None:
    dev = hil_device()  # scenario=None: the marker's scenario and keywords
    assert dev.scenario.id == 1 and not dev.lockstep
    if dev.emulator is not None:
        assert dev.emulator.clock.name == "realtime"
    run = dev.run(lambda t, th: ZERO3, n_samples=200)
    # the device keeps its own pace: the host sees fresh samples in order, maybe not all of them
    assert np.all(np.diff(run.k) >= 1)
    assert run.t[-1] >= 0.199


def test_teardown_zeroes_the_brakes_even_when_the_controller_fails(hil_device) -> None:
    dev = hil_device(1)

    def controller(t, theta):
        if t >= 0.05:
            raise ZeroDivisionError("the user's controller failed")
        return (0.3, 0.2, 0.1)

    with pytest.raises(ZeroDivisionError):
        dev.run(controller, duration=0.2)
    if dev.emulator is not None:
        # lockstep: with no further command the device does not advance, so its watchdog never
        # trips — only the close's zero commands bring the setpoint down
        assert dev.emulator.brake.setpoint == (0.3, 0.2, 0.1)
    dev.close()
    assert dev.client.closed and dev.client.commands_sent == 50 + dev.client.zero_repeats
    if dev.emulator is not None:
        assert dev.final_setpoint == ZERO3
        assert tuple(dev.emulator.truth()["currents"][-1]) == ZERO3  # applied, not only received
    else:
        assert dev.process.returncode == 0
    dev.close()  # idempotent (the fixture closes again)


def test_host_runs_continue_one_another_and_f_true_is_the_emulator_s_truth() -> None:
    with HilDevice(HilOptions(timeout=5.0), 2) as dev:
        first = dev.run(lambda t, th: ZERO3, n_samples=150)
        second = dev.run(lambda t, th: ZERO3, n_samples=150)  # the sample after the first run's last
    truth = dev.truth()  # after the close: the device has computed every sample answered
    timeouts = dev.emulator.clock.stats.timeouts
    assert timeouts == 0  # the device never had to advance alone: every sample was answered
    k = np.concatenate([first.k, second.k])
    np.testing.assert_array_equal(k, np.arange(300))
    np.testing.assert_allclose(np.concatenate([first.t, second.t]), np.arange(300) * 1e-3, atol=1e-12)
    F = np.concatenate([first.F_true, second.F_true])
    np.testing.assert_allclose(F, truth["F_user"][:300], atol=6e-4)  # TRUTH frames: 1 mN, none missing


def test_the_hub_runs_the_emulator_in_another_process() -> None:
    n = 300
    dev = HilDevice(HilOptions(interface="hub"), 3)
    try:
        run = dev.run(lambda t, th: ZERO3, n_samples=n)
        assert dev.emulator is None and dev.process is not None and dev.process.pid != os.getpid()
        with pytest.raises(RuntimeError, match="another process"):
            dev.truth()
    finally:
        dev.close()
    np.testing.assert_array_equal(run.k, np.arange(n))
    # S3's operator: a ±0.4 N square wave on z at 2 Hz, nothing on x and y (TRUTH frames, 1 mN)
    expect = 0.4 * np.where((run.t * 2.0) % 1.0 < 0.5, 1.0, -1.0)
    np.testing.assert_allclose(run.F_true[:, 2], expect, atol=1e-3)
    np.testing.assert_allclose(run.F_true[:, :2], 0.0, atol=1e-3)
    assert dev.process.returncode == 0, dev.process_output
    m = re.search(r"cmd ok=(\d+) rejected=(\d+) ignored=(\d+)", dev.process_output)
    assert m, dev.process_output
    ok, rejected, ignored = map(int, m.groups())
    assert rejected == 0 and ignored == 10 and ok == n - 10 + dev.client.zero_repeats  # the zeros arrived


def test_socketcan_skips_with_the_reason_when_the_kernel_has_none(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_can="""
        def test_uses_the_device(hil_device):
            dev = hil_device(1)
            assert dev.run(lambda t, th: (0.0, 0.0, 0.0), n_samples=20).k[-1] == 19
    """)
    result = pytester.runpytest("--hil-interface", "socketcan", "-rs", "-p", "no:cacheprovider")
    reason = socketcan_unavailable(HilOptions(interface="socketcan").socketcan_channel)
    if reason is None:
        result.assert_outcomes(passed=1)
    else:
        result.assert_outcomes(skipped=1)
        result.stdout.fnmatch_lines([f"*{reason[:60]}*"])
        with pytest.raises(HilUnavailable, match=re.escape(reason[:40])):
            HilDevice(HilOptions(interface="socketcan"), 1).open()


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="virtual, hub, socketcan.*'can0'"):
        HilOptions(interface="can0")
    with pytest.raises(ValueError, match="timeout"):
        HilOptions(timeout=0)
    with pytest.raises(ValueError, match="not ideal sensing"):
        HilDevice(HilOptions(), 1, sensing=Sensing("ideal"))
    with pytest.raises(ValueError, match="does not fit the wire"):
        HilDevice(HilOptions(), 1, sensing=Sensing("encoder_kalman", encoder_bits=20))
    with pytest.raises(ValueError, match="unknown scenario"):
        HilDevice(HilOptions(), 99)
    changed = paper_scenarios()[1].with_(duration=1.0)
    with pytest.raises(ValueError, match="scenario_file"):
        HilDevice(HilOptions(interface="hub"), changed)
    with pytest.raises(ValueError, match="staggered"):
        HilDevice(HilOptions(interface="hub"), 1,
                  sensing=Sensing("encoder_kalman", offsets_counts=(0.1, 0.0, 0.0)))
    dev = HilDevice(HilOptions(), 1)
    with pytest.raises(ValueError, match="exactly one of n_samples or duration"):
        dev.run(lambda t, th: ZERO3, n_samples=5, duration=1.0)
    dev.close()  # never started: nothing to do, nothing raised
