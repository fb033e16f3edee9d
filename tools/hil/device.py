"""One emulated device on a bus, for hardware-in-the-loop tests: :class:`HilDevice`.

Three transports (``HilOptions.interface``):

* ``virtual`` — python-can's in-process ``virtual`` bus; the emulator runs in a thread of this
  process (the fastest, the default);
* ``hub`` — a private hub (``driver.bus.hub.Hub`` on a free 127.0.0.1 port); the host joins it with
  python-can's ``socketcand`` client and the emulator runs in ANOTHER process (``haptics sim``);
* ``socketcan`` — a real SocketCAN channel (``vcan0`` unless told otherwise); the emulator runs in a
  thread of this process on its own socket. :func:`socketcan_unavailable` says why it cannot be
  used here (no AF_CAN, no such channel, channel down); :class:`HilUnavailable` carries that reason.

Lockstep (the default) makes a run exact and independent of the machine's load: the device
advances one sample per BRAKE_CMD it receives (``firmware_sim/emulator.py``), with a lockstep timeout
so long (``HilOptions.timeout``) that it never advances on its own. So a host loop "wait for
ENCODER k, answer with one BRAKE_CMD" sees exactly the samples an offline run sees.

Order matters on every transport: the host's bus is opened before the device sends anything (a
frame sent before a receiver exists is gone), and the host waits only for the ENCODER node's
heartbeat — the brake node's first heartbeat follows the first command in lockstep.

:meth:`HilDevice.close` always sends zero currents first (``DeviceClient.close``), waits until the
in-process emulator has applied them, then stops the emulator (thread or process) and closes the
buses and the hub.
"""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from driver.client import DeviceClient
from driver.protocol import WIRE_BITS, NodeIds
from estimator.mat3 import ZERO3, Vec3
from estimator.scenario import Scenario, load_scenario_file
from estimator.sensing import STAGGERED, Sensing
from firmware_sim.emulator import Emulator, resolve_scenario
from firmware_sim.faults import FaultConfig

INTERFACES = ("virtual", "hub", "socketcan")
SOCKETCAN_CHANNEL_ENV = "HAPTICS_SOCKETCAN_CHANNEL"
ROOT = Path(__file__).resolve().parents[2]
#: the device's encoders by default: 14 bits/rev, staggered mounting offsets, Kalman rates on the host
DEFAULT_SENSING = Sensing("encoder_kalman", encoder_bits=14)
BOOT_SAMPLES = 10  # the emulator's boot phase (commands ignored), the same in `haptics sim`

Controller = Callable[[float, Vec3], Vec3]  # (t [s], θ [rad]) -> brake currents [A]
_serial = itertools.count()


class HilUnavailable(RuntimeError):
    """The chosen transport cannot be used on this machine; the message says why (a test skips)."""


@dataclass(frozen=True)
class HilOptions:
    """Which transport, which channel, how long a lockstep wait may take."""

    interface: str = "virtual"
    channel: str | None = None  # virtual: a fresh one per device; socketcan: vcan0; hub: vcan0
    timeout: float = 30.0  # [s] lockstep waits and start-up; generous (a loaded CI machine)

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise ValueError(f"HIL interface must be one of {', '.join(INTERFACES)}, got {self.interface!r}")
        if not (isinstance(self.timeout, int | float) and self.timeout > 0):
            raise ValueError(f"HIL timeout must be a number of seconds > 0, got {self.timeout!r}")

    @property
    def socketcan_channel(self) -> str:
        return self.channel or os.environ.get(SOCKETCAN_CHANNEL_ENV) or "vcan0"


def socketcan_unavailable(channel: str) -> str | None:
    """Why SocketCAN channel ``channel`` cannot be used here, or None when it can."""
    if not hasattr(socket, "AF_CAN"):
        return "no SocketCAN in this Python/OS: socket.AF_CAN is missing (Linux only)"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as e:
        return f"no SocketCAN in this kernel: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {e}"
    how = ("create it: `sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up "
           f"vcan0`, or name another channel with --hil-channel / {SOCKETCAN_CHANNEL_ENV}")
    try:
        s.bind((channel,))
    except OSError as e:
        return f"SocketCAN works but channel {channel!r} cannot be opened ({e}); {how}"
    finally:
        s.close()
    try:  # bind succeeds on a down interface; sending would then fail with ENETDOWN
        with open(f"/sys/class/net/{channel}/flags") as f:
            up = int(f.read(), 16) & 0x1
    except (OSError, ValueError):
        up = 1  # no sysfs: let the run find out
    if not up:
        return f"SocketCAN channel {channel!r} is down: `sudo ip link set up {channel}`"
    return None


def load_scenario(scenario: int | str | Scenario, scenario_file: str | os.PathLike | None = None) -> Scenario:
    """A paper scenario by id, a Scenario, or the scenario with id ``scenario`` in ``scenario_file``."""
    if scenario_file is None:
        return resolve_scenario(scenario)
    table = {str(s.id): s for s in load_scenario_file(scenario_file)}
    key = str(scenario.id if isinstance(scenario, Scenario) else scenario)
    if key not in table:
        raise ValueError(f"{scenario_file}: no scenario {key!r} (has {', '.join(table)})")
    return table[key]


@dataclass
class HostRun:
    """What a host loop saw and sent, one row per sample (host side only: works on every transport)."""

    t: np.ndarray  # (n,) device time k·dt [s]
    k: np.ndarray  # (n,) sample number
    theta: np.ndarray  # (n, 3) decoded joint angles [rad]
    currents: np.ndarray  # (n, 3) the commanded coil currents [A]
    F_true: np.ndarray  # (n, 3) the TRUTH frames' user force [N] (NaN where none arrived)


class HilDevice:
    """The emulator on a bus plus (optionally) a :class:`DeviceClient` on the host side.

    ``with HilDevice(HilOptions(), scenario=2) as dev: dev.run(controller, duration=1.0)``;
    or ``open()`` (buses only), build something on :attr:`host_bus` (a Daemon), then ``start()``.
    """

    def __init__(self, options: HilOptions | None = None, scenario: int | str | Scenario = 1, *,
                 scenario_file: str | os.PathLike | None = None, lockstep: bool = True,
                 sensing: Sensing | None = None, truth_frames: bool = True, node_base: int = 0x100,
                 client: bool = True, watchdog: float = 0.005, faults: FaultConfig | None = None) -> None:
        self.options = opts = options or HilOptions()
        self.scenario = load_scenario(scenario, scenario_file)
        self.scenario_file = None if scenario_file is None else Path(scenario_file)
        self.sensing = sensing = DEFAULT_SENSING if sensing is None else sensing
        if sensing.ideal:
            raise ValueError("a HIL device senses with its encoders: use Sensing('encoder_kalman', ...), "
                             "not ideal sensing (that exists only offline)")
        if sensing.encoder_bits > WIRE_BITS:
            raise ValueError(f"encoder_bits={sensing.encoder_bits} does not fit the wire (at most 16 bits)")
        self.lockstep = bool(lockstep)
        self.truth_frames = bool(truth_frames)
        self.ids = NodeIds(node_base)
        self.dt = self.scenario.dt
        self.watchdog = watchdog
        self.faults = faults
        self._want_client = client
        if opts.interface == "hub":
            self._check_subprocess_args()
        self.host_bus: can.BusABC | None = None
        self.device_bus: can.BusABC | None = None
        self.hub = None
        self.emulator: Emulator | None = None
        self.process: subprocess.Popen | None = None
        self.process_output = ""
        self.client: DeviceClient | None = None
        self.final_setpoint: Vec3 | None = None  # the brake node's setpoint after close (in-process)
        self._truth: list[tuple[int, Vec3]] = []  # (counter, force) of every TRUTH frame, in order
        self._truth_cursor = 0  # frames before this one belong to earlier runs
        self._answered = -1  # client.k of the last sample answered by run()
        self._opened = self._started = self._closed = False

    # ------------------------------------------------------------------ set-up
    def _check_subprocess_args(self) -> None:
        """`haptics sim` in another process takes a scenario id (and file) and staggered or zero offsets."""
        if self.scenario_file is None and not isinstance(self.scenario.id, int):
            raise ValueError("interface 'hub' runs the emulator in another process: give a paper scenario id "
                             "or scenario_file=..., not a Scenario object")
        if self.scenario_file is None and resolve_scenario(self.scenario.id) != self.scenario:
            raise ValueError("interface 'hub': the Scenario differs from paper scenario "
                             f"{self.scenario.id}; write it to a file and pass scenario_file=...")
        if self.sensing.offsets_counts not in (STAGGERED, ZERO3):
            raise ValueError("interface 'hub': `haptics sim` mounts the encoders with staggered (0, 1/3, 2/3 "
                             f"count) or zero offsets, not {self.sensing.offsets_counts}")
        if self.faults is not None:
            raise ValueError("interface 'hub': fault injection needs the in-process emulator "
                             "(virtual or socketcan)")

    def open(self) -> HilDevice:
        """Open the buses (host side first) and, for ``hub``, the hub; nothing is sent yet."""
        if self._opened:
            return self
        self._opened = True
        opts = self.options
        if opts.interface == "virtual":
            chan = opts.channel or f"hil-{os.getpid()}-{next(_serial)}"
            self.host_bus = can.Bus(interface="virtual", channel=chan)
            self.device_bus = can.Bus(interface="virtual", channel=chan)
        elif opts.interface == "socketcan":
            chan = opts.socketcan_channel
            reason = socketcan_unavailable(chan)
            if reason is not None:
                raise HilUnavailable(reason)
            from driver.bus.transport import open_bus

            ids = self.ids
            self.host_bus = open_bus(None, interface="socketcan", channel=chan,
                                     can_filters=[{"can_id": ids.base, "can_mask": 0x7F0}])
            self.device_bus = open_bus(None, interface="socketcan", channel=chan,
                                       can_filters=[{"can_id": ids.brake_cmd, "can_mask": 0x7FF}])
        else:
            from driver.bus.hub import DEFAULT_CHANNEL, Hub
            from driver.bus.transport import open_bus

            self.hub = Hub(port=0, channel=opts.channel or DEFAULT_CHANNEL).start()
            self.host_bus = open_bus(None, interface="socketcand", port=self.hub.port,
                                     channel=self.hub.channel)
        return self

    def start(self) -> HilDevice:
        """Start the emulator (thread or process) and, if asked for, the client (encoder node heard)."""
        if self._started:
            return self
        self.open()
        self._started = True
        if self._want_client:  # before the device talks: the client must not miss sample 0
            self.client = DeviceClient(self.host_bus, self.ids, encoder_bits=self.sensing.encoder_bits,
                                       period=self.dt)
            self.client.on_truth = self._on_truth
        if self.options.interface == "hub":
            self._spawn()
        else:
            clock = "lockstep" if self.lockstep else "realtime"
            self.emulator = Emulator(
                self.device_bus, self.scenario, ids=self.ids, clock=clock,
                lockstep_timeout=self.options.timeout, truth_frames=self.truth_frames, faults=self.faults,
                watchdog=self.watchdog, encoder_bits=self.sensing.encoder_bits,
                encoder_offsets=self.sensing.offsets_rad)
            self.emulator.start()
        if self.client is not None:
            try:
                self.client.wait_for_nodes(self.options.timeout, nodes=("encoder",))
            except TimeoutError as err:
                raise TimeoutError(f"{err}{self._process_note()}") from None
        return self

    def _spawn(self) -> None:
        scn = self.scenario
        cmd = [sys.executable, "-m", "tools.cli", "sim", "--interface", "socketcand",
               "--port", str(self.hub.port), "--channel", self.hub.channel, "--node-base", hex(self.ids.base),
               "--scenario", str(scn.id),
               "--encoder-bits", str(self.sensing.encoder_bits), "--watchdog", repr(self.watchdog),
               "--status-every", "0"]
        if self.scenario_file is not None:
            cmd += ["--scenario-file", str(self.scenario_file)]
        if self.sensing.offsets_counts == STAGGERED:
            cmd.append("--stagger")
        if self.lockstep:
            cmd += ["--lockstep", "--lockstep-timeout", repr(self.options.timeout)]
        if self.truth_frames:
            cmd.append("--truth")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.process = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True)

    def _process_note(self) -> str:
        p = self.process
        if p is None or p.poll() is None:
            return ""
        self.process_output = p.communicate()[0]
        return f"; `haptics sim` exited with {p.returncode}: {self.process_output.strip()[-2000:]}"

    def _on_truth(self, force: Vec3, counter: int) -> None:
        self._truth.append((counter, force))

    # ------------------------------------------------------------------ driving
    def run(self, controller: Controller, n_samples: int | None = None,
            duration: float | None = None) -> HostRun:
        """The host loop through the client: per ENCODER sample, ``controller(t, θ)`` → BRAKE_CMD.

        ``t`` is the device time k·dt [s], ``θ`` the decoded joint angles [rad]; the controller
        returns three coil currents [A] (a current the wire cannot carry is sent as zero and
        counted by the client). Runs ``n_samples`` samples or ``duration`` s of device time."""
        if (n_samples is None) == (duration is None):
            raise ValueError("run(): give exactly one of n_samples or duration")
        n = int(n_samples) if n_samples is not None else int(round(duration / self.dt))
        if n < 1:
            raise ValueError(f"run(): need at least one sample, got {n}")
        self.start()
        c = self.client
        if c is None:
            raise RuntimeError("this HilDevice was made with client=False: drive host_bus yourself")
        dt, timeout = self.dt, self.options.timeout
        k = np.empty(n, dtype=np.int64)
        th = np.empty((n, 3))
        cur = np.empty((n, 3))
        counters = np.empty(n, dtype=np.int64)
        for i in range(n):
            # a sample already received and not answered (during the last run's tail, or with the
            # nodes' heartbeats) is answered first: in lockstep the device waits for exactly that
            if c.counter is None or c.k <= self._answered:
                if not c.wait_encoder(timeout):
                    raise TimeoutError(f"no ENCODER frame within {timeout:g} s at host sample {i} (device "
                                       f"sample {c.k + 1}){self._process_note()}")
            t = c.k * dt
            currents = tuple(controller(t, c.theta))
            c.send_brake(currents)  # type: ignore[arg-type]
            self._answered = c.k
            k[i], counters[i] = c.k, c.counter
            th[i], cur[i] = c.theta, currents
        if self.truth_frames:
            self._await_truth(int(counters[-1]))
        return HostRun(t=k * dt, k=k, theta=th, currents=cur, F_true=self._match_truth(counters))

    def _await_truth(self, counter: int, limit: float = 0.5) -> None:
        """The last sample's TRUTH frame follows its ENCODER frame: wait for it (briefly)."""
        end = time.monotonic() + limit
        c = self.client
        while not any(ctr == counter for ctr, _ in self._truth[self._truth_cursor:][-4:]):
            left = end - time.monotonic()
            if left <= 0:
                return
            c.poll(min(left, 0.01))  # type: ignore[union-attr]

    def _match_truth(self, counters: np.ndarray) -> np.ndarray:
        """TRUTH frames (in order, one per sample) onto their samples by the 8-bit counter."""
        out = np.full((len(counters), 3), np.nan)
        frames = self._truth
        j = self._truth_cursor
        for i, ctr in enumerate(counters):
            at = j
            while at < len(frames) and frames[at][0] != ctr:
                at += 1
            if at < len(frames):  # else: this sample's frame was lost; keep looking from j
                out[i] = frames[at][1]
                j = at + 1
        self._truth_cursor = j
        return out

    def truth(self) -> dict[str, np.ndarray]:
        """The emulator's recorded truth (``Emulator.truth()``); in-process transports only."""
        if self.emulator is None:
            raise RuntimeError("truth(): the emulator runs in another process (interface 'hub'); use the "
                               "TRUTH frames (HostRun.F_true, the daemon's F_true telemetry)")
        return self.emulator.truth()

    # ------------------------------------------------------------------ tear-down
    def close(self) -> None:
        """Zero currents, always; then stop the emulator, the process, the buses and the hub.

        Raises (after everything is closed) if the emulator thread crashed or `haptics sim` failed."""
        if self._closed:
            return
        self._closed = True
        problems: list[str] = []
        try:
            if self.client is not None:
                self.client.close()
            emu = self.emulator
            if emu is not None:
                self._wait_zero(emu)
                emu.stop()
                self.final_setpoint = emu.brake.setpoint
                if emu.thread_error is not None:
                    problems.append(f"the emulator thread crashed: {emu.thread_error!r}")
            if self.process is not None:
                problems += self._stop_process()
        finally:
            for bus in (self.host_bus, self.device_bus):
                if bus is not None:
                    try:
                        bus.shutdown()
                    except Exception as err:  # one bus failing to close must not keep the others open
                        problems.append(f"bus shutdown failed: {err!r}")
            if self.hub is not None:
                self.hub.stop()
        if problems:
            raise RuntimeError("HIL device: " + "; ".join(problems))

    def _wait_zero(self, emu: Emulator, limit: float = 2.0) -> None:
        """Give the device the time to apply the zero commands already on the bus (lockstep: at once)."""
        if not emu.running or self.client is None or self.client.commands_sent == 0:
            return
        end = time.monotonic() + limit
        while emu.brake.setpoint != ZERO3 and emu.running and time.monotonic() < end:
            time.sleep(0.002)

    def _stop_process(self) -> list[str]:
        p = self.process
        assert p is not None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)  # `haptics sim` stops cleanly and exits 0
        try:
            self.process_output = p.communicate(timeout=max(10.0, self.options.timeout / 3))[0]
        except subprocess.TimeoutExpired:
            p.kill()
            self.process_output = p.communicate()[0]
            return ["`haptics sim` did not stop on SIGTERM within the timeout (killed)"]
        if p.returncode != 0:
            return [f"`haptics sim` exited with {p.returncode}: {self.process_output.strip()[-2000:]}"]
        return []

    def __enter__(self) -> HilDevice:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["DEFAULT_SENSING", "INTERFACES", "Controller", "HilDevice", "HilOptions", "HilUnavailable",
           "HostRun", "load_scenario", "socketcan_unavailable", "BOOT_SAMPLES"]
