"""``haptics`` pytest plugin: hardware-in-the-loop fixtures on the emulated device.

Registered through the ``pytest11`` entry point (``haptics = "tools.hil"``), so any pytest run in
an environment where passive-haptics is installed has it — no conftest needed.

Options (defaults: the in-process ``virtual`` bus)::

    --hil-interface virtual|hub|socketcan   virtual: emulator in this process; hub: a private hub on
                                            127.0.0.1 with `haptics sim` in another process;
                                            socketcan: a real SocketCAN channel (skips with the
                                            reason when this kernel has none); default
                                            $HAPTICS_HIL_INTERFACE, else virtual
    --hil-channel NAME                      socketcan channel (default vcan0 or
                                            $HAPTICS_SOCKETCAN_CHANNEL); virtual/hub: channel name
    --hil-timeout S                         lockstep waits and start-up (default 30 s)
    --hil-conformance                       add the protocol's conformance rules as test items
                                            (tools/conformance/plugin.py: --hil-conformance-faults,
                                            --hil-conformance-external, --hil-node-base)

Fixtures:

``hil_device(scenario=1, *, scenario_file=None, lockstep=True, sensing=None, truth_frames=True,
node_base=0x100, client=True, watchdog=0.005, faults=None)``
    factory: a started :class:`~tools.hil.device.HilDevice` — ``.client`` (a
    ``driver.client.DeviceClient``, encoder node heard), ``.emulator`` (the in-process
    ``Emulator``; None on ``hub``), ``.run(controller, n_samples=|duration=)`` (the host loop:
    ``controller(t, θ) -> currents``, returns a :class:`~tools.hil.device.HostRun`), ``.truth()``.
    ``scenario=None`` takes the test's ``hil_scenario`` marker. Closed at teardown: zero currents
    first, always, then the emulator/process, buses and hub.
``hil_client`` / ``hil_emulator``
    the client / the running lockstep emulator of one device made from the ``hil_scenario``
    marker (``@pytest.mark.hil_scenario(2, lockstep=True)``; default scenario 1).
    ``hil_emulator`` skips on ``hub`` (the emulator is in another process).
``hil_daemon(scenario=1, *, observer="auto", sensing=None, n_cycles=None, duration=None,
lockstep=True, scenario_file=None, node_base=0x100, config=None)``
    factory: runs the control daemon against a fresh device, returns a
    :class:`~tools.hil.daemon_run.DaemonRun` (telemetry, truth, summary, ``.table3()``).
``hil_app``
    a connected app client (``driver.app.Device``: ``state()``, ``states(rate)``, ``set_force``,
    ``set_scene``, ``release``) of a daemon with its app endpoint on a free loopback port, against
    a lockstep emulator of the ``hil_scenario`` marker's scenario (marker keywords: HilDevice's, and
    ``observer``, ``config``, ``token``). ``hil_app.hil`` is the :class:`~tools.hil.app_run.AppRun`
    (``.daemon``, ``.device``, ``.connect()`` for a second client). At teardown the loop stops
    (brakes zero), then the endpoint and the device.
``hil_options``
    the session's :class:`~tools.hil.device.HilOptions`.

The heavy imports (python-can, numba kernels) happen only when a fixture is used, so the plugin
costs nothing in a pytest run that does not use it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from driver.app import Device
    from driver.client import DeviceClient
    from firmware_sim.emulator import Emulator

    from .daemon_run import DaemonRun
    from .device import HilDevice, HilOptions

_INTERFACES = ("virtual", "hub", "socketcan")  # tools.hil.device.INTERFACES, without importing it
INTERFACE_ENV = "HAPTICS_HIL_INTERFACE"  # the default of --hil-interface (e.g. for a CI guest with vcan0)


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("haptics-hil", "hardware-in-the-loop (passive-haptics)")
    g.addoption("--hil-interface", choices=_INTERFACES, default=os.environ.get(INTERFACE_ENV) or "virtual",
                help="bus for the HIL fixtures: virtual (in-process, default), hub (emulator in another "
                     f"process through a private hub), socketcan (a real channel); default ${INTERFACE_ENV}")
    g.addoption("--hil-channel", default=None, metavar="NAME",
                help="channel: socketcan (default vcan0 or $HAPTICS_SOCKETCAN_CHANNEL); virtual/hub name")
    g.addoption("--hil-timeout", type=float, default=30.0, metavar="S",
                help="lockstep waits and start-up timeout of the HIL fixtures (default 30 s)")
    from tools.conformance.plugin import add_options

    add_options(g)


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list) -> None:
    from tools.conformance.plugin import collect

    collect(session, config, items)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "hil_scenario(scenario, **kw): scenario (and HilDevice keywords, e.g. lockstep=False) "
        "of the hil_client / hil_emulator fixtures and of hil_device(scenario=None)")


@pytest.fixture(scope="session")
def hil_options(pytestconfig: pytest.Config) -> HilOptions:
    from .device import HilOptions

    return HilOptions(interface=pytestconfig.getoption("hil_interface"),
                      channel=pytestconfig.getoption("hil_channel"),
                      timeout=pytestconfig.getoption("hil_timeout"))


def _marker_args(request: pytest.FixtureRequest) -> tuple[Any, dict]:
    m = request.node.get_closest_marker("hil_scenario")
    if m is None:
        return 1, {}
    if len(m.args) > 1:
        raise pytest.UsageError("hil_scenario takes one positional argument (the scenario id), "
                                f"got {m.args!r}")
    return (m.args[0] if m.args else 1), dict(m.kwargs)


@pytest.fixture
def hil_device(hil_options: HilOptions, request: pytest.FixtureRequest) -> Iterator[Callable[..., HilDevice]]:
    from .device import HilDevice, HilUnavailable

    made: list[HilDevice] = []

    def make(scenario: Any = None, **kw: Any) -> HilDevice:
        if scenario is None:
            scenario, marked = _marker_args(request)
            kw = {**marked, **kw}
        dev = HilDevice(hil_options, scenario, **kw)
        made.append(dev)
        try:
            return dev.start()
        except HilUnavailable as err:
            pytest.skip(str(err))

    yield make
    errors = []
    for dev in reversed(made):
        try:
            dev.close()
        except Exception as err:  # close every device, then report
            errors.append(err)
    if errors:
        raise errors[0]


@pytest.fixture
def _hil_marked(hil_device: Callable[..., HilDevice]) -> HilDevice:
    return hil_device()


@pytest.fixture
def hil_client(_hil_marked: HilDevice) -> DeviceClient:
    assert _hil_marked.client is not None
    return _hil_marked.client


@pytest.fixture
def hil_emulator(_hil_marked: HilDevice) -> Emulator:
    if _hil_marked.emulator is None:
        pytest.skip("hil_emulator: with --hil-interface hub the emulator runs in another process")
    return _hil_marked.emulator


@pytest.fixture
def hil_daemon(hil_options: HilOptions) -> Callable[..., DaemonRun]:
    from .daemon_run import run_daemon
    from .device import HilUnavailable

    def run(scenario: Any = 1, **kw: Any) -> DaemonRun:
        try:
            return run_daemon(hil_options, scenario, **kw)
        except HilUnavailable as err:
            pytest.skip(str(err))

    return run


@pytest.fixture
def hil_app(hil_options: HilOptions, request: pytest.FixtureRequest) -> Iterator[Device]:
    from .app_run import AppRun
    from .device import HilUnavailable

    scenario, kw = _marker_args(request)
    run = AppRun(hil_options, scenario, **kw)
    try:
        run.start()
    except HilUnavailable as err:
        pytest.skip(str(err))
    assert run.client is not None
    run.client.hil = run  # type: ignore[attr-defined]
    try:
        yield run.client
    finally:
        run.close()
