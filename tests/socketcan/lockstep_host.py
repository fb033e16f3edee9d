"""A minimal host for lockstep runs on a real bus, driven from the test's own thread.

Per sample k: wait (blocking receive) for the device's ENCODER frame with counter k, optionally answer
with one BRAKE_CMD, then let the emulator compute sample k (``run_for(1)``). The emulator's lockstep
clock waits for that command — it is already on the bus — so the run is exact to the sample; when the
host stays silent the clock's timeout is set to 0 (no frame is coming, nothing to wait for).
Nothing here depends on wall-clock rates, so the ~11x slower emulated guest gives the same result.
"""

from __future__ import annotations

import can

from driver.protocol import BrakeCommand, NodeIds, decode_encoder, encode_brake_cmd
from estimator.mat3 import Vec3
from firmware_sim.emulator import Emulator

ANSWER_TIMEOUT = 30.0  # s; generous: inside the emulated guest everything is slow
TAIL_TIMEOUT = 1.0  # s; the last tick's frames are on the bus before finish() looks


class RecordingBus:
    """Wraps the emulator's bus and keeps every frame it sent (ID, payload), in order."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.sent: list[tuple[int, bytes]] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)
        self.sent.append((msg.arbitration_id, bytes(msg.data)))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)


class LockstepHost:
    """The host side; ``frames`` holds ``(tick, msg)`` for every device frame received, where ``tick``
    is the device sample whose computation sent it: tick k sends ENCODER k+1 first, then the brake
    node's frames of sample k, so the frames after ENCODER k+1 and before the next ENCODER come from
    tick k (one socket's frames arrive in order); ENCODER k itself is recorded under k."""

    def __init__(self, emu: Emulator, bus: can.BusABC, ids: NodeIds) -> None:
        self.emu, self.bus, self.ids = emu, bus, ids
        self.frames: list[tuple[int, can.Message]] = []
        self.sent: list[BrakeCommand] = []
        self.encoder: list = []  # EncoderSample per sample
        self._counter = 0
        self._tick = -1  # sample whose frames are arriving now (-1: boot, before ENCODER 0)
        emu.begin()

    def wait_encoder(self, k: int) -> None:
        """Receive until ENCODER of sample k (its counter k mod 256) has arrived."""
        while True:
            msg = self.bus.recv(ANSWER_TIMEOUT)
            if msg is None:
                raise AssertionError(f"no ENCODER frame for sample {k} within {ANSWER_TIMEOUT} s")
            if msg.arbitration_id == self.ids.encoder:
                s = decode_encoder(bytes(msg.data))
                assert s.counter == k & 0xFF, f"ENCODER counter {s.counter}, expected sample {k}"
                self.encoder.append(s)
                self._tick = k - 1
                self.frames.append((k, msg))
                return
            self.frames.append((self._tick, msg))

    def step(self, k: int, currents: Vec3 | None) -> None:
        """One lockstep sample: ENCODER k in, the answer (None: stay silent) out, the device computes k."""
        self.wait_encoder(k)
        if currents is None:
            self.emu.clock.timeout = 0.0
        else:
            cmd = BrakeCommand(currents, self._counter)
            self._counter = (self._counter + 1) & 0xFF
            self.bus.send(can.Message(arbitration_id=self.ids.brake_cmd, is_extended_id=False,
                                      data=encode_brake_cmd(cmd)))
            self.sent.append(cmd)
            self.emu.clock.timeout = ANSWER_TIMEOUT
        self.emu.run_for(1)

    def finish(self, n: int) -> None:
        """After ``n`` steps: the frames of the last tick (ENCODER n, then the brake node's)."""
        self.wait_encoder(n)
        while (msg := self.bus.recv(TAIL_TIMEOUT)) is not None:  # already sent: they follow at once
            self.frames.append((self._tick, msg))
