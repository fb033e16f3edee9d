"""Where the daemon's loop, the device emulator and the hub run on one host, and at what priority.

Each of ``haptics daemon``, ``haptics sim`` and ``haptics hub`` chooses for itself (``--placement
auto``, the default) by the same rule, so the README's tour, typed as it is, gets what ``haptics
bench loop`` measured best on this 2-vCPU VM (docs/realtime.md):

* **shared**, where SCHED_FIFO is permitted: the daemon's loop on the last CPU at SCHED_FIFO 10,
  blocking on the bus, so each frame preempts whatever runs there at once; the emulator on the
  same CPU at normal priority, spinning the whole period (``sim_spin``) so that CPU never idles (a
  halted vCPU here wakes late); a separate hub there too, one priority above the loop (it only
  forwards, then blocks). The other CPUs are left to the kernel's and the VM's own threads.
* **apart**, where SCHED_FIFO is refused: the loop spins (``spin``) on the last CPU at normal
  priority, the emulator and the hub on the other CPUs. A FIFO spinner would starve the kernel.
* **off**: nothing pinned, nothing prioritised (one CPU, or ``--placement off``).

Explicit settings win: a ``--cpu``/``--rt-priority``/``--spin`` given on the command line or in the
daemon's config replaces the chosen one. A lockstep emulator blocks on the host's commands, so it
takes no placement. Every process says in its first status line what it chose and why.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from driver.bus.rt import companion_cpus, fifo_refusal

KINDS = ("auto", "shared", "apart", "off")
#: the default of every ``--placement`` (tests and benches that place their processes themselves set
#: it to "off" for the children they start)
ENV = "HAPTICS_PLACEMENT"
#: measured on the 2-vCPU VM (docs/realtime.md, "bench loop")
SHARED = {"rt_priority": 10, "spin": 0.0, "sim_spin": 0.0006}
APART = {"rt_priority": 0, "spin": 0.0009, "sim_spin": 0.00055}


@dataclass(frozen=True)
class Placement:
    kind: str  # "shared" | "apart" | "off"
    loop_cpu: int | None  # the daemon's loop CPU (None: not pinned)
    rt_priority: int  # the loop's SCHED_FIFO priority (0: normal scheduling)
    spin: float  # [s] the daemon polls this long before a frame is due (0: it blocks)
    sim_spin: float  # [s] the emulator's --spin
    why: str

    @property
    def shared(self) -> bool:
        return self.kind == "shared"

    def companion_cpus(self) -> set[int] | None:
        """Where the emulator and the hub run (None: anywhere)."""
        return companion_cpus(self.loop_cpu, self.shared) if self.kind != "off" else None

    @property
    def hub_priority(self) -> int:
        return min(self.rt_priority + 1, 99) if self.rt_priority else 0

    @property
    def sim_priority(self) -> int:
        """The emulator's SCHED_FIFO priority: none when shared (a FIFO spinner would starve the loop's
        CPU), one below the loop when apart with a FIFO loop."""
        return 0 if self.shared or not self.rt_priority else max(self.rt_priority - 1, 1)

    def describe(self, role: str) -> str:
        """One line: what ``role`` ("daemon", "sim", "hub") runs with, and why."""
        if self.kind == "off":
            return f"placement off: no CPU pinning, normal priority ({self.why})"
        cpus = self.companion_cpus()
        where = "any CPU" if cpus is None else "CPU " + ",".join(map(str, sorted(cpus)))
        if role == "daemon":
            cpu = f"loop on CPU {self.loop_cpu}" if self.loop_cpu is not None else "loop unpinned"
            prio = f" at SCHED_FIFO {self.rt_priority}" if self.rt_priority else " at normal priority"
            wait = (", blocking on the bus" if not self.spin
                    else f", polling {self.spin * 1e3:g} ms before each frame")
            what = cpu + prio + wait
        elif role == "sim":
            what = f"emulator on {where}, spinning {self.sim_spin * 1e3:g} ms of each period" + (
                f" at SCHED_FIFO {self.sim_priority}" if self.sim_priority else "")
        else:
            what = f"hub on {where}" + (f" at SCHED_FIFO {self.hub_priority}" if self.hub_priority else "")
        return f"placement {self.kind}: {what} ({self.why})"


def default_kind() -> str:
    """``$HAPTICS_PLACEMENT`` if set (and valid), else "auto"."""
    kind = os.environ.get(ENV, "auto")
    return kind if kind in KINDS else "auto"


def add_placement_arg(parser, role: str) -> None:
    """``--placement auto|shared|apart|off`` for a command of ``role`` ("daemon", "sim", "hub")."""
    parser.add_argument(
        "--placement", choices=KINDS, default=None,
        help=f"where this {role} runs and at what priority (default auto, or ${ENV}): shared where "
             "SCHED_FIFO is permitted (loop, emulator and hub on the last CPU, the loop at FIFO 10 "
             "blocking, the emulator spinning), else apart (the loop polling on the last CPU, the "
             "others elsewhere); off: no pinning. Explicit --cpu/--rt-priority/--spin win")


def choose(kind: str = "auto", priority: int | None = None, cpus: set[int] | None = None) -> Placement:
    """The placement for ``kind`` on this host (module docstring); ``priority`` the loop's FIFO
    priority for shared (default 10). ``shared`` that cannot be had raises ValueError naming why."""
    if kind not in KINDS:
        raise ValueError(f"placement must be one of {', '.join(KINDS)}, got {kind!r}")
    if kind == "off":
        return Placement("off", None, 0, APART["spin"], 0.0, "--placement off")
    if cpus is None:
        cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    if len(cpus) < 1:
        return Placement("off", None, 0, APART["spin"], 0.0, "CPU affinity unavailable here")
    loop = max(cpus)
    prio = SHARED["rt_priority"] if priority is None else int(priority)
    refusal = fifo_refusal(prio) if prio else "no SCHED_FIFO asked for (priority 0)"
    if refusal is None and kind in ("auto", "shared"):
        return Placement("shared", loop, prio, SHARED["spin"], SHARED["sim_spin"],
                         f"SCHED_FIFO {prio} permitted: the loop preempts the emulator on CPU {loop}, "
                         "the other CPUs are left to the kernel")
    if kind == "shared":
        raise ValueError(f"placement shared needs SCHED_FIFO for the loop: {refusal}")
    if len(cpus) < 2:
        return Placement("off", None, 0, APART["spin"], 0.0,
                         f"one CPU and no SCHED_FIFO ({refusal}): nothing to place")
    return Placement("apart", loop, 0, APART["spin"], APART["sim_spin"],
                     f"SCHED_FIFO refused ({refusal}): the loop polls on CPU {loop}, the emulator and "
                     "the hub on the others")


def apply_to_process(cpus: set[int] | None, priority: int = 0) -> list[str]:
    """Pin this process to ``cpus`` and give it SCHED_FIFO ``priority`` (0: leave it); the
    refusals, as warnings (never raises)."""
    from driver.bus.rt import set_fifo

    warnings = []
    if cpus:
        try:
            os.sched_setaffinity(0, cpus)
        except (OSError, AttributeError) as err:
            warnings.append(f"CPU affinity {sorted(cpus)} refused ({err})")
    if priority:
        try:
            set_fifo(priority)
        except (OSError, ValueError, AttributeError) as err:
            warnings.append(f"SCHED_FIFO {priority} refused ({err})")
    return warnings
