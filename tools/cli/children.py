"""Child ``haptics`` processes for the tools that run several (demo, benches)."""

from __future__ import annotations

import signal
import subprocess


def stop_child(proc: subprocess.Popen | None, sig: int = signal.SIGTERM, timeout: float = 10.0) -> str:
    """Ask a child to stop with ``sig``, kill it after ``timeout`` s; returns its output."""
    if proc is None:
        return ""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out or ""
