"""A cached kernel that calls a kernel of another file recompiles when that file changes: numba
alone keys the cache to the caller's own file and loads the old callee (estimator/_jit.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CALLEE = "from estimator._jit import njit\n\n\n@njit\ndef f():\n    return {}\n"
CALLER = ("from estimator._jit import njit\nfrom estimator.callee import f\n\n\n@njit\n"
          "def g():\n    return f() + 0\n")


def _run(proj: Path) -> str:
    p = subprocess.run([sys.executable, "-c", "from estimator.caller import g; print(g())"], cwd=proj,
                       capture_output=True, text=True, timeout=300, env={"PATH": "/usr/bin:/bin"})
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout.strip()


def test_a_changed_callee_in_another_file_is_recompiled_not_loaded_stale(tmp_path):
    pkg = tmp_path / "estimator"
    pkg.mkdir()
    shutil.copy(ROOT / "estimator" / "_jit.py", pkg / "_jit.py")
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(CALLER)
    (pkg / "callee.py").write_text(CALLEE.format(1))
    assert _run(tmp_path) == "1"
    assert any((pkg / "__pycache__").glob("caller.g-*.nbi"))  # cached on disk indeed
    assert _run(tmp_path) == "1"  # loaded from the cache
    (pkg / "callee.py").write_text(CALLEE.format(2))  # only the callee's file changes
    assert _run(tmp_path) == "2"


def test_only_the_project_s_kernels_get_the_project_s_cache_key():
    import numba

    from estimator.kinematics import fk

    @numba.njit(cache=True)
    def someone_elses() -> int:  # another numba user in the same process
        return 1

    assert type(fk._cache._impl._locator).__name__ == "_InTree"
    assert type(someone_elses._cache._impl._locator) is numba.core.caching.InTreeCacheLocator
