"""Figures of the fault campaign (``haptics bench faults --plots DIR``), from the campaign's
results (:mod:`tools.bench.faults`): estimate error vs frame loss, the watchdog after SIGKILL, the
resynchronisation after a reboot, and the encoder stream under duplicates and delay spikes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from estimator.metrics import direction_error_deg


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(ax, xlabel: str, ylabel: str | None, title: str, **legend) -> None:
    """Axis labels, title, grid and legend, as every campaign figure has them."""
    ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, **({"axis": legend.pop("grid_axis")} if "grid_axis" in legend else {}))
    ax.legend(**{"fontsize": 8, **legend})


def _save(fig, path: str | Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p


def plot_loss(path: str | Path, loss: list[dict], offline: dict | None = None) -> Path:
    """(a) mean direction error vs loss rate; (b) direction error over time, clean vs worst loss."""
    plt = _plt()
    ok = [r for r in loss if "mean_direction_error_deg" in r]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    rates = [100 * r["rate"] for r in ok]
    ax.plot(rates, [r["mean_direction_error_deg"] for r in ok], "o-", label="daemon through the bus")
    if offline is not None:
        ax.axhline(offline["mean_direction_error_deg"], ls="--", color="0.5", label="offline, same sensing")
    _label(ax, "frame loss each way [%]", "mean direction error [deg]",
           f"(a) S{ok[0]['scenario']}: estimate vs random frame loss" if ok else "(a)")
    for r in (ok[0], ok[-1]) if ok else ():
        e = direction_error_deg(r["_F_true"], r["_F_hat"])
        w = 50  # 50 ms moving mean over the controlled samples
        sm = np.convolve(e, np.ones(w) / w, mode="same")
        bx.plot(r["_t"], sm, lw=1.0, label=f"{100 * r['rate']:g} % loss")
    _label(bx, "device time [s]", "direction error, 50-sample mean [deg]", "(b) over the run")
    return _save(fig, path)


def plot_kill(path: str | Path, kill: dict, window_ms: tuple[float, float] = (-30.0, 25.0)) -> Path:
    """The largest coil drive current around each SIGKILL (t = 0), with the 10 ms bound."""
    plt = _plt()
    ticks = kill["_ticks"]
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for i, r in enumerate(kill["_runs"]):
        if "_t_kill" not in r:
            continue
        t = (ticks[:, 0] - r["_t_kill"]) / 1e6
        sel = (t >= window_ms[0]) & (t <= window_ms[1])
        line, = ax.step(t[sel], np.max(ticks[sel, 2:5], axis=1) * 1e3, where="post", lw=1.2,
                        label=f"kill {i + 1}: zero after {r['kill_to_zero_ms']:.1f} ms")
        ax.axvline((r["_t_last"] - r["_t_kill"]) / 1e6, ls=":", color=line.get_color(), lw=1.0)
    ax.axvline(0.0, color="k", lw=1.2)
    ax.axvspan(0.0, 10.0, color="0.9", zorder=0, label="kill + 10 ms")
    _label(ax, "time from SIGKILL [ms]  (dotted: the last command the node applied before its watchdog)",
           "largest coil drive current [mA]",
           "Daemon killed: the brake node's 5 ms watchdog zeroes the currents")
    return _save(fig, path)


def plot_reboot(path: str | Path, reboot: dict, window_ms: tuple[float, float] = (-10.0, 40.0)) -> Path:
    """Frames the brake node got around a reboot (t = 0) and what it made of them."""
    from tools.bench.faults.harness import VERDICTS

    plt = _plt()
    t0 = reboot["_t_reboot"]
    fig, ax = plt.subplots(figsize=(8, 3.8))
    sent = (np.asarray(reboot["_sent_t"], dtype=float) - t0) / 1e6
    sel = (sent >= window_ms[0]) & (sent <= window_ms[1])
    ax.plot(sent[sel], np.zeros(sel.sum()), "|", ms=12, color="tab:blue", label="daemon sends BRAKE_CMD")
    rx = np.array([(t, v) for t, v in reboot["_rx"]], dtype=float)
    if len(rx):
        rt = (rx[:, 0] - t0) / 1e6
        for name, y, color in (("ok", 2, "tab:green"), ("ignored", 1, "tab:orange")):
            m = (rx[:, 1] == VERDICTS.index(name)) & (rt >= window_ms[0]) & (rt <= window_ms[1])
            ax.plot(rt[m], np.full(m.sum(), y), "o", ms=4, color=color, label=f"brake node: {name}")
    ax.axvline(0.0, color="k", lw=1.2, label=f"reboot ({reboot['node']})")
    ax.axvline(reboot["reboot_resync_ms"], color="tab:red", ls="--",
               label=f"resynchronised: {reboot['reboot_resync_ms']:.1f} ms")
    ax.set_yticks([0, 1, 2], ["sent", "ignored\n(booting)", "accepted"])
    ax.set_ylim(-0.6, 2.6)
    _label(ax, "time from the reboot [ms]", None,
           "Node reboot mid-run: commands ignored while the node boots, then accepted",
           grid_axis="x", fontsize=7, loc="center right")
    return _save(fig, path)


def plot_spikes(path: str | Path, dup: dict) -> Path:
    """Each ENCODER frame on the bus: how many samples behind the newest one it is (0: in time)."""
    from tools.bench.faults.dup_delay import stale_by_sequence

    plt = _plt()
    seq = np.asarray(dup["_enc_seq"], dtype=float)
    t = (np.asarray(dup["_enc_t"][:len(seq)], dtype=float) - dup["_enc_t"][0]) / 1e9
    behind = np.maximum.accumulate(seq) - seq
    stale = np.asarray(stale_by_sequence(list(dup["_enc_seq"])), dtype=bool)
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.plot(t[~stale], behind[~stale], ".", ms=2, color="tab:blue", label="fresh")
    ax.plot(t[stale], behind[stale], "x", ms=4, color="tab:red",
            label=f"stale: {int(stale.sum())} (host counted {dup['host_stale_frames']})")
    for s in dup["spikes"]:
        color = "tab:orange" if s["link"] == "tx" else "tab:green"
        ax.axvspan(s["start"], s["start"] + s["length"], color=color, alpha=0.3, lw=0)
    _label(ax, "device time [s]  (orange: spike on the device's frames, green: on the host's)",
           "samples behind the newest",
           f"ENCODER frames with {100 * dup['duplicate']:g} % duplicates and delay spikes")
    return _save(fig, path)


def write_all(folder: str | Path, loss: list[dict] | None = None, offline: dict | None = None,
              kill: dict | None = None, reboot: dict | None = None, dup: dict | None = None) -> list[Path]:
    """Every figure whose data is given, into ``folder``; returns the paths."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    out = []
    if loss:
        out.append(plot_loss(d / "faults_loss.png", loss, offline))
    if kill and kill.get("_runs"):
        out.append(plot_kill(d / "faults_kill.png", kill))
    if reboot:
        out.append(plot_reboot(d / "faults_reboot.png", reboot))
    if dup:
        out.append(plot_spikes(d / "faults_spikes.png", dup))
    return out
