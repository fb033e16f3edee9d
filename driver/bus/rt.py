"""Real-time hygiene for the control loop (docs/realtime.md; measured on this machine).

* **Timer slack 1 ns** (``prctl(PR_SET_TIMERSLACK)``): the default 50 µs slack adds ~50–100 µs to
  every blocking wait, i.e. to the reaction to each encoder frame.
* **GC**: ``gc.collect(); gc.freeze()`` after start-up moves the whole set-up heap out of the
  collector's sight; in the loop the collector is disabled and the loop calls :func:`idle_collect`
  in its slack (a gen-0 collection of only the objects made since, tens of µs).
* **GIL switch interval 0.5 ms** (from CPython's 5 ms): a helper thread (the telemetry writer)
  that holds the GIL when a frame arrives hands it over after at most this long.
* **SCHED_FIFO and CPU affinity**, optional: applied to the calling thread (Linux semantics of
  pid 0), so start helper threads before calling :func:`apply` — they keep normal priority.
  When the kernel refuses (EPERM without CAP_SYS_NICE / RLIMIT_RTPRIO, no such CPU) the loop runs
  on with a warning, as ros2_control does — never silently, as CHAI3D does.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import os
import sys
from dataclasses import dataclass, field

log = logging.getLogger("driver.bus.rt")

PR_SET_TIMERSLACK = 29
GC_IDLE_THRESHOLD = 700  # gen-0 allocations before an idle collection (CPython's own default)
SWITCH_INTERVAL = 0.0005  # s: 3.07 ms → 0.59 ms loop lateness beside a busy thread (measured here)


def set_timer_slack(ns: int = 1) -> bool:
    """Set this thread's timer slack [ns]; False (and nothing changed) where prctl is unavailable."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int, sig: int = 15) -> None:
    """In a child before exec (``preexec_fn``): get ``sig`` (SIGTERM: a logger flushes and closes)
    when the parent dies, even by SIGKILL, instead of running on as an orphan. Linux only; a no-op
    elsewhere. ``parent``: the parent's pid, to catch a parent that died before the call."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)


def child_placement(cpus: set[int] | None, priority: int):
    """A ``preexec_fn`` that places a child process: pinned to ``cpus`` (if any) and at SCHED_FIFO
    ``priority`` (if > 0; refused: normal scheduling, the caller reports what it asked)."""
    def setup() -> None:
        if cpus:
            os.sched_setaffinity(0, cpus)
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError:
                pass

    return setup


@dataclass
class RtState:
    """What :func:`apply` did, so :func:`restore` can undo it; ``warnings`` are the refusals."""

    gc_was_enabled: bool = True
    switch_interval: float = 0.005
    froze: bool = False
    slack: bool = False
    policy: tuple[int, int] | None = None  # previous (policy, priority) if changed
    affinity: set[int] | None = None  # previous CPU set if changed
    warnings: list[str] = field(default_factory=list)
    fifo: bool = False
    cpu: int | None = None


def apply(priority: int | None = None, cpu: int | None = None, freeze: bool = True) -> RtState:
    """Prepare the calling thread for the loop; never raises for a refused request (warns)."""
    st = RtState(gc_was_enabled=gc.isenabled(), switch_interval=sys.getswitchinterval())
    sys.setswitchinterval(SWITCH_INTERVAL)
    st.slack = set_timer_slack(1)
    if not st.slack:
        st.warnings.append("timer slack could not be set (prctl unavailable): waits may overshoot ~50 µs")
    if cpu is not None:
        try:
            old = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {int(cpu)})
            st.affinity, st.cpu = old, int(cpu)
        except (OSError, ValueError, AttributeError) as err:
            st.warnings.append(f"CPU affinity {cpu} refused ({err}); running on any CPU")
    if priority:
        try:
            st.policy, st.fifo = set_fifo(priority), True
        except (OSError, ValueError, AttributeError) as err:
            st.warnings.append(f"SCHED_FIFO priority {priority} refused ({err}); running at normal priority")
    for w in st.warnings:
        log.warning(w)
    if freeze:
        gc.collect()
        gc.freeze()
        st.froze = True
    gc.disable()
    return st


def set_fifo(priority: int) -> tuple[int, int]:
    """SCHED_FIFO ``priority`` for the calling thread; the old (policy, priority); raises if refused."""
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        raise ValueError(f"priority must be {lo}..{hi}")
    old = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    return old


def restore_policy(old: tuple[int, int]) -> str | None:
    """Put back a (policy, priority) that :func:`set_fifo` returned; the error, if refused."""
    try:
        os.sched_setscheduler(0, old[0], os.sched_param(old[1]))
    except OSError as err:
        return str(err)
    return None


def fifo_refusal(priority: int) -> str | None:
    """Why this thread may not run at SCHED_FIFO ``priority`` (None: it may); tried, then undone."""
    try:
        old = set_fifo(priority)
    except (OSError, ValueError, AttributeError) as err:
        return str(err) or type(err).__name__
    restore_policy(old)
    return None


def companion_cpus(cpu: int | None, shared: bool) -> set[int] | None:
    """The CPUs for a process that runs beside a loop pinned to ``cpu``: that CPU itself
    (``shared``) or all the others this process may use; None for no pinning (nothing left)."""
    if cpu is None:
        return None
    return {cpu} if shared else (os.sched_getaffinity(0) - {cpu}) or None


def idle_collect(threshold: int = GC_IDLE_THRESHOLD) -> bool:
    """In the loop's slack: a gen-0 collection if enough objects piled up; True if it ran."""
    if gc.get_count()[0] >= threshold:
        gc.collect(0)
        return True
    return False


def restore(st: RtState) -> None:
    """Undo :func:`apply` (GC back on, old policy and affinity)."""
    if st.policy is not None and (err := restore_policy(st.policy)) is not None:
        log.warning("could not restore the scheduling policy: %s", err)
    if st.affinity is not None:
        try:
            os.sched_setaffinity(0, st.affinity)
        except OSError as err:
            log.warning("could not restore the CPU affinity: %s", err)
    if st.froze:
        gc.unfreeze()
    sys.setswitchinterval(st.switch_interval)
    if st.gc_was_enabled:
        gc.enable()
