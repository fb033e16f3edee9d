"""The devices the conformance kit can test, and how each gets from one sample to the next.

* :class:`EmulatorTarget` — our emulator in this process, lockstep, advanced by the tester itself
  (``Emulator.run_for(1)``): exact to the sample and fast, on any bus it is given (``virtual``,
  a SocketCAN channel inside the CI guest). Firmware faults come from ``FaultConfig.firmware``.
* :class:`ProcessTarget` — ``haptics sim --lockstep`` in another process through a bus (the hub):
  it advances on each command, or on its lockstep timeout when the tester stays silent; reboots
  by SIGUSR1.
* :class:`ExternalTarget` — any device already on the bus, in real time (it advances on its own);
  a reboot only with a command that power-cycles it (``--reboot-cmd``), else that rule is skipped.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import can

from driver.protocol import NodeIds

ROOT = Path(__file__).resolve().parents[2]


class EmulatorTarget:
    name = "emulator (in-process, lockstep)"
    sample_timeout = 0.0

    def __init__(self, bus: can.BusABC, *, node_base: int = 0x100, faults=None, watchdog: float = 0.005,
                 scenario: int = 1) -> None:
        from firmware_sim.emulator import Emulator

        self.emu = Emulator(bus, scenario, ids=NodeIds(node_base), clock="lockstep", lockstep_timeout=60.0,
                            faults=faults, watchdog=watchdog, record=False)

    def start(self) -> None:
        self.emu.begin()

    def advance(self, answered: bool) -> None:
        # the frames the tester sent are on the bus already: wait for them, or not at all if none
        self.emu.clock.timeout = 60.0 if answered else 0.0
        self.emu.run_for(1)

    def reboot(self) -> str | None:
        self.emu.request_reboot("both")
        return None

    def close(self) -> None:
        pass


class ProcessTarget:
    name = "haptics sim --lockstep (another process)"

    def __init__(self, bus_args: list[str], *, node_base: int = 0x100, faults: str | None = None,
                 watchdog: float = 0.005, lockstep_timeout: float = 0.2) -> None:
        self.sample_timeout = lockstep_timeout
        self.cmd = [sys.executable, "-m", "tools.cli", "sim", *bus_args, "--node-base", hex(node_base),
                    "--lockstep", "--lockstep-timeout", repr(lockstep_timeout), "--watchdog", repr(watchdog),
                    "--status-every", "0"] + (["--faults", str(faults)] if faults else [])
        self.proc: subprocess.Popen | None = None
        self.output = ""

    def start(self) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)

    def advance(self, answered: bool) -> None:
        pass  # it advances on the command, or on its lockstep timeout

    def reboot(self) -> str | None:
        if self.proc is None or self.proc.poll() is not None:
            return "the emulator process is not running"
        self.proc.send_signal(signal.SIGUSR1)
        return None

    def close(self) -> None:
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:
            self.output = p.communicate(timeout=30)[0] or ""
        except subprocess.TimeoutExpired:
            p.kill()
            self.output = p.communicate()[0] or ""


class ExternalTarget:
    name = "a device on the bus (real time)"
    sample_timeout = 0.05

    def __init__(self, reboot_cmd: str | None = None) -> None:
        self.reboot_cmd = reboot_cmd

    def start(self) -> None:
        pass

    def advance(self, answered: bool) -> None:
        pass

    def reboot(self) -> str | None:
        if not self.reboot_cmd:
            return "no way to power-cycle this device (give --reboot-cmd)"
        p = subprocess.run(shlex.split(self.reboot_cmd), capture_output=True, text=True, timeout=60)
        if p.returncode != 0:
            return f"--reboot-cmd failed (exit {p.returncode}): {p.stderr.strip()[:200]}"
        return None

    def close(self) -> None:
        pass
