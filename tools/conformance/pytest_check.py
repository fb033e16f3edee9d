"""The conformance rules as pytest items: ``pytest --hil-conformance`` (tools/hil adds this module's
items to the session; tools/conformance/plugin.py says against which device)."""

from __future__ import annotations

import pytest

from tools.conformance.rules import IDS


@pytest.fixture(scope="session")
def conformance_results(pytestconfig: pytest.Config) -> dict:
    from tools.conformance.plugin import session_results

    return session_results(pytestconfig)


@pytest.mark.parametrize("rule", IDS)
def test_conformance(rule: str, conformance_results: dict) -> None:
    r = conformance_results[rule]
    if r.status == "skip":
        pytest.skip(f"{rule}: {r.message}")
    assert r.status == "pass", f"{rule} ({r.section}, docs/protocol.md): {r.message}"
