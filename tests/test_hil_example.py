"""The user example (examples/test_my_controller.py) runs as a user would run it: a plain pytest in
a directory with no conftest, the fixtures coming from the installed plugin's entry point."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools.hil.device import socketcan_unavailable

pytest_plugins = ["pytester"]
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "test_my_controller.py"


def test_the_user_example_passes_with_the_plugin_from_its_entry_point(pytester: pytest.Pytester,
                                                                      hil_options) -> None:
    if hil_options.interface == "socketcan":
        reason = socketcan_unavailable(hil_options.socketcan_channel)
        if reason is not None:
            pytest.skip(reason)
    pytester.makepyfile(test_my_controller=EXAMPLE.read_text(encoding="utf-8"))
    assert not (pytester.path / "conftest.py").exists()
    args = ["--hil-interface", hil_options.interface] + (
        ["--hil-channel", hil_options.channel] if hil_options.channel else [])
    result = pytester.runpytest(*args, "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)
    # without the entry point's plugin (named "haptics") the fixture does not exist
    result = pytester.runpytest("-p", "no:haptics", "-p", "no:cacheprovider")
    result.assert_outcomes(errors=1)
    result.stdout.fnmatch_lines(["*fixture 'hil_device' not found*"])
