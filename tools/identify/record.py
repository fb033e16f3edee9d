"""A calibration recording on the emulator, through the bus: the device in lockstep on python-can's
``virtual`` bus, a minimal host answering every ENCODER sample, and every frame of both ends written
to a log (python-can's Logger), as ``haptics log`` would record a real device. For the tests and the
measured runs of docs/devices.md; a real device is recorded with ``haptics log`` / ``--log-can``.

Each sample: the host waits for ENCODER k (decoded by its DeviceClient), answers one BRAKE_CMD
(``controller(k, θ)``, default zero current: brakes released), and the emulator computes sample k.
Frames are logged with the device's time (k·dt, a frame's order within the sample kept), so the log
does not depend on this machine's speed.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable
from pathlib import Path

import can

from driver.client import DeviceClient
from estimator.mat3 import ZERO3, Vec3
from estimator.params import DeviceParams
from estimator.scenario import Scenario
from firmware_sim.emulator import Emulator
from firmware_sim.encoder_node import staggered_offsets
from tools.atomic import atomic_path

Controller = Callable[[int, Vec3], Vec3]  # (sample k, θ [rad]) -> currents [A]
_serial = itertools.count()


def record(scn: Scenario, path: str | os.PathLike, n: int, *, params: DeviceParams | None = None,
           encoder_bits: int = 14, stagger: bool = True, controller: Controller | None = None,
           truth: bool = True) -> Path:
    """Run ``n`` samples of ``scn`` (its ``plant`` applied to ``params``) and log every frame to
    ``path`` (written whole or not at all); returns the path."""
    chan = f"record-{os.getpid()}-{next(_serial)}"
    dev_bus = can.Bus(interface="virtual", channel=chan)
    host_bus = can.Bus(interface="virtual", channel=chan)
    frames: list[can.Message] = []
    try:
        emu = Emulator(dev_bus, scn, params=params, clock="lockstep", lockstep_timeout=30.0,
                       truth_frames=truth, encoder_bits=encoder_bits,
                       encoder_offsets=staggered_offsets(encoder_bits) if stagger else ZERO3)
        client = DeviceClient(host_bus, encoder_bits=encoder_bits, period=scn.dt)
        emu.begin()
        sub = 0.0

        def take(msg: can.Message, k: int) -> None:
            nonlocal sub
            sub += 1e-6  # keep the order of the frames within one sample
            msg.timestamp = k * scn.dt + sub
            frames.append(msg)

        k = 0
        for _ in range(n):
            while True:  # until the next ENCODER sample (the frames before it belong to the last tick)
                msg = host_bus.recv(30.0)
                if msg is None:
                    raise RuntimeError(f"the emulator sent no ENCODER frame for sample {k} within 30 s")
                take(msg, k)
                if client.handle(msg):
                    break
            k, sub = client.k, 0.0
            frames[-1].timestamp = k * scn.dt  # the ENCODER frame opens its sample
            cur = ZERO3 if controller is None else tuple(controller(k, client.theta))
            before = client.commands_sent
            client.send_brake(cur)
            if client.commands_sent > before:
                cmd = can.Message(arbitration_id=client.ids.brake_cmd, is_extended_id=False,
                                  data=bytes(client._cmd.data))
                take(cmd, k)
            emu.run_for(1)
        while (msg := host_bus.recv(0.05)) is not None:  # the last tick's frames
            take(msg, k)
        if emu.error is not None:
            raise RuntimeError(f"the emulated device faulted: {emu.error}")
    finally:
        dev_bus.shutdown()
        host_bus.shutdown()
    out = Path(path)
    with atomic_path(out) as part:
        writer = can.Logger(str(part))
        for m in frames:
            writer(m)
        writer.stop()
    return out
