"""Emulator + daemon + app endpoint in one process, for testing apps: :class:`AppRun` (``hil_app``).

The device is a :class:`~tools.hil.device.HilDevice` (lockstep by default: one sample per brake
command, so a run does not depend on the machine's speed), the daemon is configured as
:func:`~tools.hil.daemon_run.run_daemon` configures it (the scenario's scene, observer, the
sensing's velocity filter) plus a mailbox, and its endpoint listens on a free loopback port. The endpoint
runs in its own process (as under ``haptics daemon``). The daemon's ``run()`` blocks, so it runs
in a thread; :meth:`AppRun.close` stops it (the brakes go
to zero, always), then the endpoint and the device. Device time (``state.t``) is the clock an app
test should read: in lockstep it runs as fast as the loop answers, not at 1 kHz of wall time.
"""

from __future__ import annotations

import os
import threading
import time

from driver.app import Device, connect
from driver.app.bridge import AppBridge
from driver.app.shared import AppPort
from driver.daemon import Daemon
from estimator.scenario import Scenario
from estimator.sensing import Sensing

from .daemon_run import daemon_config
from .device import HilDevice, HilOptions


class AppRun:
    """``with AppRun(options, scenario=1) as run: run.client.set_scene(...)``."""

    def __init__(self, options: HilOptions | None = None, scenario: int | str | Scenario = 1, *,
                 observer: str = "auto", sensing: Sensing | None = None, lockstep: bool = True,
                 scenario_file: str | os.PathLike | None = None, config: dict | None = None,
                 token: str | None = None, server_kw: dict | None = None, **device_kw) -> None:
        self.options = options or HilOptions()
        self.device = HilDevice(self.options, scenario, scenario_file=scenario_file, lockstep=lockstep,
                                sensing=sensing, truth_frames=True, client=False, **device_kw)
        scn = self.device.scenario
        self.config = daemon_config(scn, observer, encoder_bits=self.device.sensing.encoder_bits,
                                    node_base=self.device.ids.base, lockstep=lockstep,
                                    timeout=self.options.timeout, scenario_file=scenario_file, config=config)
        self.token = token
        self.server_kw = dict(server_kw or {})  # AppServer keywords (message_rate, max_clients)
        self.daemon: Daemon | None = None
        self.server: AppBridge | None = None
        self.app_port: AppPort | None = None
        self.client: Device | None = None
        self.summary: dict | None = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> AppRun:
        dev = self.device
        try:
            dev.open()
            self.app_port = AppPort()
            self.daemon = Daemon(dev.host_bus, self.config, velocity=dev.sensing.velocity_filter(dev.dt),
                                 status=None, app=self.app_port)
            self.server = AppBridge(self.daemon, "127.0.0.1", 0, self.token, server=self.server_kw).start()
            dev.start()
            self._thread = threading.Thread(target=self._run, name="hil-daemon", daemon=True)
            self._thread.start()
            self._wait_running()
            self.client = connect("127.0.0.1", self.server.port, self.token, timeout=self.options.timeout)
        except BaseException:
            self.close()
            raise
        return self

    def _wait_running(self) -> None:
        """Until the loop has run a cycle (the nodes' heartbeats heard: the hello names them)."""
        end = time.monotonic() + self.options.timeout
        while self.daemon.cycles == 0:  # type: ignore[union-attr]
            if self.error is not None or not self._thread.is_alive():  # type: ignore[union-attr]
                raise RuntimeError(f"the daemon's loop did not start: {self.error!r}")
            if time.monotonic() > end:
                raise TimeoutError(f"the daemon ran no cycle within {self.options.timeout:g} s")
            time.sleep(0.005)

    def _run(self) -> None:
        try:
            self.summary = self.daemon.run()  # type: ignore[union-attr]
        except BaseException as err:  # seen by close() and the test
            self.error = err

    @property
    def port(self) -> int:
        assert self.server is not None
        return self.server.port

    def connect(self, token: str | None = None) -> Device:
        """Another client of the same endpoint (closed by the caller)."""
        return connect("127.0.0.1", self.port, token if token is not None else self.token,
                       timeout=self.options.timeout)

    def close(self) -> None:
        """Client, loop (brakes zero), endpoint, device; raises the loop's error, if it had one."""
        try:
            if self.client is not None:
                self.client.close()
            if self.daemon is not None:
                self.daemon.stop()
            if self._thread is not None:
                self._thread.join(self.options.timeout)
        finally:
            if self.server is not None:
                self.server.stop()
            self.device.close()
            if self.app_port is not None:
                self.app_port.close()
        if self.error is not None:
            raise RuntimeError(f"the daemon's loop failed: {self.error!r}") from self.error

    def __enter__(self) -> AppRun:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["AppRun"]
