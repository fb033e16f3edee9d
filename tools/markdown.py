"""Markdown tables that commands write for the docs (``--markdown PATH``), so every number in a doc
is one a command printed.

``PATH`` is a file, written whole, or ``FILE.md#NAME``: the block between the lines
``<!-- NAME -->`` and ``<!-- /NAME -->`` of an existing file, replaced in place (a doc then holds
its generated tables inline; the markers must already be there, so a typo cannot append a table
to the wrong file). Each table carries its provenance: the command, the date and the commit.
"""

from __future__ import annotations

import datetime as _dt
import re
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class MarkdownTargetError(ValueError):
    """The ``--markdown`` target cannot be written (no such block, not a file)."""


def commit() -> str:
    """The checkout's short commit (``+dirty`` with uncommitted changes to the code), or 'unknown'
    outside git."""
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return "unknown"
        # the docs are what these tables are written into: only changes to the code count
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":!docs", ":!README.md"], cwd=ROOT, capture_output=True, text=True,
                               timeout=5).stdout.strip()
        return rev.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(argv: Sequence[str] | None = None, extra: str = "") -> str:
    """One italic line: which command made the table, when (UTC) and at which commit."""
    args = list(sys.argv[1:] if argv is None else argv)
    cmd = "haptics " + " ".join(shlex.quote(a) for a in args)
    when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"*`{cmd}`, {when}, commit {commit()}{'; ' + extra if extra else ''}*"


def table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table (cells as given; '|' escaped)."""
    def cell(v: object) -> str:
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(cell(h) for h in header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def _locate(target: str) -> tuple[Path, str, str | None, int, int]:
    """(file, block, its text, start, end of the block's body); raises MarkdownTargetError."""
    path_s, _, block = target.partition("#")
    path = Path(path_s)
    if not block:
        if path.is_dir():
            raise MarkdownTargetError(f"--markdown {target}: is a folder, expected a file")
        return path, "", None, 0, 0
    if not re.fullmatch(r"[\w.-]+", block):
        raise MarkdownTargetError(f"--markdown {target}: a block name is letters, digits, '-', '_', '.'")
    try:
        doc = path.read_text(encoding="utf-8")
    except OSError as err:
        raise MarkdownTargetError(f"--markdown {target}: cannot read {path}: {err.strerror}") from None
    begin, end = f"<!-- {block} -->", f"<!-- /{block} -->"
    i, j = doc.find(begin), doc.find(end)
    if i < 0 or j < i:
        raise MarkdownTargetError(f"--markdown {target}: {path} has no block '{begin}' … '{end}'")
    return path, block, doc, i + len(begin), j


def check(target: str) -> None:
    """Fail now (before a long run) if ``target`` could not be written."""
    _locate(target)


def write(target: str, text: str) -> Path:
    """Write ``text`` to ``target`` (``PATH`` or ``PATH#NAME``, module docstring); returns the file."""
    path, block, doc, i, j = _locate(target)
    body = text.rstrip("\n") + "\n"
    if not block:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(body, encoding="utf-8")
    else:
        path.write_text(doc[:i] + "\n" + body + doc[j:], encoding="utf-8")  # type: ignore[index]
    return path
