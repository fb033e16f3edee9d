"""`haptics daemon`'s app endpoint options: refused hosts and taken ports are clear errors (exit 2)."""

from __future__ import annotations

import socket

from conftest import free_port

from tools.cli import main


def test_a_non_loopback_app_host_without_a_token_is_refused(capsys) -> None:
    rc = main(["daemon", "--interface", "virtual", "--channel", "app-cli-1", "--app-host", "0.0.0.0"])
    assert rc == 2
    assert "--app-host 0.0.0.0: not a loopback address" in capsys.readouterr().err


def test_an_app_port_out_of_range_is_refused(capsys) -> None:
    assert main(["daemon", "--interface", "virtual", "--channel", "app-cli-2", "--app-port", "70000"]) == 2
    assert "--app-port: expected 1..65535 (0: off)" in capsys.readouterr().err


def test_a_taken_app_port_names_itself_and_the_way_out(capsys, tmp_path) -> None:
    port = free_port()
    cfg = tmp_path / "d.toml"
    cfg.write_text("[device]\nheartbeat_timeout = 0.2\n[velocity]\nfilter = \"difference\"\n")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        rc = main(["daemon", "--interface", "virtual", "--channel", "app-cli-3", "--config", str(cfg),
                   "--app-port", str(port)])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"app endpoint on 127.0.0.1:{port}" in err and "--app-port 0 turns the endpoint off" in err
