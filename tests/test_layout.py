"""The architecture's import rules, checked on the source (docs/design.md, "Layout"):

* ``estimator`` imports nothing of ``driver``, ``firmware_sim`` or ``tools`` (the pure core);
* ``driver.protocol`` imports nothing else of the project; ``driver.bus`` only ``driver.protocol``;
* ``firmware_sim`` imports ``driver.protocol`` and ``driver.bus`` only, of ``driver``, and no ``tools``;
* ``driver`` never imports ``firmware_sim``;
* nothing outside ``tools`` (and the tests) imports ``tools``;
* no import circles among the project's modules (lazy imports inside functions count too);
* no file in ``tools`` over 500 lines.

Every ``import`` statement counts, wherever it is (a lazy import inside a function is still a
dependency). The checker is tested on a small synthetic tree, so it is known to fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("estimator", "firmware_sim", "driver", "tools")
MAX_TOOLS_LINES = 500


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, root: Path, known: set[str]) -> set[str]:
    """The project modules a file imports (``from pkg import sub`` resolves to the submodule)."""
    mod = module_name(path, root)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:  # `import a.b.c` of a module: its nearest known ancestor
                n = n.rpartition(".")[0]
            if n and n.split(".")[0] in PACKAGES:
                out.add(n)
    return out


def graph(root: Path) -> dict[str, set[str]]:
    files = [p for pkg in PACKAGES if (root / pkg).is_dir() for p in (root / pkg).rglob("*.py")]
    known = {module_name(p, root) for p in files}
    return {module_name(p, root): imports_of(p, root, known) for p in files}


def _within(mod: str, pkg: str) -> bool:
    return mod == pkg or mod.startswith(pkg + ".")


def rule_violations(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(g.items()):
        for dep in sorted(deps):
            why = None
            if _within(mod, "estimator") and not _within(dep, "estimator"):
                why = "estimator imports nothing of driver, firmware_sim or tools"
            elif _within(mod, "driver.protocol") and not _within(dep, "driver.protocol"):
                why = "driver.protocol imports nothing else of the project"
            elif (_within(mod, "driver.bus") and not _within(dep, "driver.bus")
                  and not _within(dep, "driver.protocol")):
                why = "driver.bus imports only driver.protocol"
            elif _within(mod, "firmware_sim") and _within(dep, "driver") and not (
                    _within(dep, "driver.protocol") or _within(dep, "driver.bus")):
                why = "firmware_sim imports only driver.protocol and driver.bus of driver"
            elif _within(mod, "driver") and _within(dep, "firmware_sim"):
                why = "driver never imports firmware_sim"
            elif _within(dep, "tools") and not _within(mod, "tools"):
                why = "nothing outside tools imports tools"
            if why:
                bad.append(f"{mod} imports {dep}: {why}")
    return bad


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), or a module importing itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in g.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def _ignore_package_init(g: dict[str, set[str]]) -> dict[str, set[str]]:
    """A package's ``__init__`` that re-exports its submodules is not a circle with them."""
    return {m: {d for d in deps if not _within(m, d) or m == d} for m, deps in g.items()}


# ---------------------------------------------------------------------- the project


def test_the_project_keeps_the_import_rules():
    assert rule_violations(graph(ROOT)) == []


def test_the_project_has_no_import_circles():
    assert cycles(_ignore_package_init(graph(ROOT))) == []


def test_no_file_in_tools_is_over_the_limit():
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "tools").rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_TOOLS_LINES}
    assert long == {}


# ---------------------------------------------------------------------- the checker itself


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


CLEAN = {
    "estimator/__init__.py": "",
    "estimator/a.py": "from . import b\n",
    "estimator/b.py": "import math\n",
    "driver/__init__.py": "",
    "driver/protocol/__init__.py": "from .codec import X\n",
    "driver/protocol/codec.py": "X = 1\n",
    "driver/bus/__init__.py": "",
    "driver/bus/rt.py": "from driver.protocol import X\n",
    "driver/client.py": "from estimator.a import b\nfrom driver.bus import rt\n",
    "firmware_sim/__init__.py": "",
    "firmware_sim/node.py": ("from driver.protocol import X\nfrom driver.bus.rt import y\n"
                             "from estimator import a\n"),
    "tools/__init__.py": "",
    "tools/cli.py": "from driver import client\nfrom firmware_sim import node\n",
}


def test_the_checker_passes_a_clean_tree(tmp_path):
    g = graph(_tree(tmp_path, CLEAN))
    assert g["firmware_sim.node"] == {"driver.protocol", "driver.bus.rt", "estimator.a"}
    assert rule_violations(g) == [] and cycles(_ignore_package_init(g)) == []


@pytest.mark.parametrize("path,line,expected", [
    ("estimator/b.py", "from driver.protocol import X", "estimator.b imports driver.protocol"),
    ("estimator/b.py", "def f():\n    from tools import cli", "estimator.b imports tools.cli"),
    ("firmware_sim/node.py", "from driver.client import Z", "firmware_sim.node imports driver.client"),
    ("firmware_sim/node.py", "import driver.bus.rt\nimport driver.client",
     "firmware_sim.node imports driver.client"),
    ("driver/bus/rt.py", "from estimator import a", "driver.bus.rt imports estimator.a"),
    ("driver/protocol/codec.py", "from driver.bus import rt", "driver.protocol.codec imports driver.bus.rt"),
    ("driver/client.py", "from firmware_sim.node import q", "driver.client imports firmware_sim.node"),
    ("driver/client.py", "import tools.cli", "driver.client imports tools.cli"),
])
def test_the_checker_catches_a_forbidden_import(tmp_path, path, line, expected):
    files = dict(CLEAN)
    files[path] = files[path] + line + "\n"
    bad = rule_violations(graph(_tree(tmp_path, files)))
    assert any(b.startswith(expected) for b in bad), bad


def test_the_checker_catches_a_circle_even_through_a_lazy_import(tmp_path):
    files = dict(CLEAN)
    files["tools/report.py"] = "from tools.figures import draw\n"
    files["tools/figures.py"] = "def draw():\n    from tools.report import VERDICTS\n"
    assert cycles(_ignore_package_init(graph(_tree(tmp_path, files)))) == [["tools.figures", "tools.report"]]
