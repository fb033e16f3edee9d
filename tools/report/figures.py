"""Figures like the paper's Fig. 4: force and joint torque, true vs estimated, and the errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from estimator.metrics import direction_error_deg, magnitude_error_pct  # noqa: E402

COLORS = {"ndo": "tab:orange", "ndo_best": "tab:green", "momentum": "tab:blue"}


def sensing_label(res) -> str:
    """'ideal sensing' or e.g. '14-bit encoders + Kalman', from a run's sensing config."""
    sensing = getattr(res, "sensing", None)
    if sensing is None or sensing.ideal:
        return "ideal sensing"
    return f"{sensing.encoder_bits}-bit encoders, {sensing.kind}"


def _finish(fig, ax, r0, path: str | Path, dpi: int) -> Path:
    """Grid on every panel, the scenario as the title, saved and closed."""
    for a in ax.flat:
        a.grid(alpha=0.3)
    scn = r0.scenario
    fig.suptitle(f"Scenario {scn.id}: {scn.name} ({sensing_label(r0)}, 1 kHz)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)


def plot_observer_run(results: list, path: str | Path) -> Path:
    """One PNG: (a–c) F_x,y,z, (d) direction error, (e–g) τ_1,2,3, (h) magnitude error."""
    path = Path(path)
    r0 = results[0]
    t = r0.t
    fig, ax = plt.subplots(4, 2, figsize=(12, 11), sharex=True)
    for i, name in enumerate("xyz"):
        a = ax[i, 0]
        a.plot(t, r0.F_true[:, i], "k", lw=1.6, label="true")
        for r in results:
            a.plot(t, r.F_hat[:, i], lw=0.9, color=COLORS.get(r.estimator), label=f"{r.estimator}")
        a.set_ylabel(f"$F_{name}$ [N]")
        a.set_title(f"({'abc'[i]}) force, {name} axis", fontsize=9, loc="left")
        b = ax[i, 1]
        b.plot(t, r0.tau_true[:, i], "k", lw=1.6, label="true")
        for r in results:
            b.plot(t, r.tau_hat[:, i], lw=0.9, color=COLORS.get(r.estimator), label=r.estimator)
        b.set_ylabel(rf"$\tau_{i + 1}$ [N·m]")
        b.set_title(f"({'efg'[i]}) joint {i + 1} torque", fontsize=9, loc="left")
    for r in results:
        ax[3, 0].plot(t, direction_error_deg(r.F_true, r.F_hat), lw=0.8, color=COLORS.get(r.estimator),
                      label=r.estimator)
        ax[3, 1].plot(t, magnitude_error_pct(r.F_true, r.F_hat), lw=0.8, color=COLORS.get(r.estimator),
                      label=r.estimator)
    ax[3, 0].set_ylabel("direction error [deg]")
    ax[3, 0].set_title("(d) angle between $F_{in}$ and $\\hat F$", fontsize=9, loc="left")
    ax[3, 1].set_ylabel("magnitude error [%]")
    ax[3, 1].set_title("(h) $|\\,\\|\\hat F\\| - \\|F_{in}\\|\\,| / \\|F_{in}\\|$", fontsize=9, loc="left")
    for a in (ax[3, 0], ax[3, 1]):
        hi = max(np.nanpercentile(direction_error_deg(r.F_true, r.F_hat), 99) for r in results)
        a.set_ylim(0, max(1.0, 1.5 * hi) if a is ax[3, 0] else None)
        a.set_xlabel("time [s]")
    ax[3, 1].set_ylim(0, max(1.0, 1.5 * max(
        np.nanpercentile(magnitude_error_pct(r.F_true, r.F_hat), 99) for r in results)))
    ax[0, 0].legend(fontsize=8, ncol=4, loc="upper right")
    return _finish(fig, ax, r0, path, dpi=110)


def plot_control_run(results: list, path: str | Path) -> Path:
    """Figs. 5–6 style, one PNG: (a–c) force vs estimates, (e–g) controller output with the true
    vs the estimated user force, (i–k) brake torque asked vs applied, (d) direction error,
    (h) magnitude error, (l) normalised torque error |τ_applied| − |τ_asked| over τ_max."""
    path = Path(path)
    plain = [r for r in results if not r.compensated]
    comp = [r for r in results if r.compensated]
    r0 = plain[0]
    main = next((r for r in plain if r.estimator == "momentum"), plain[-1])
    main_c = next((r for r in comp if r.estimator == main.estimator), None)
    t = r0.t
    fig, ax = plt.subplots(4, 3, figsize=(15, 12), sharex=True)
    for i, name in enumerate("xyz"):
        a = ax[0, i]
        a.plot(t, r0.F_true[:, i], "k", lw=1.6, label="true")
        for r in plain:
            a.plot(t, r.F_hat[:, i], lw=0.9, color=COLORS.get(r.estimator), label=r.estimator)
        a.set_ylabel(f"$F_{name}$ [N]")
        a.set_title(f"({'abc'[i]}) user force, {name}", fontsize=9, loc="left")
        b = ax[1, i]
        b.plot(t, main.F_d[:, i], color="0.6", lw=1.0, ls="--", label="desired $F_d$")
        b.plot(t, main.F_disp_true[:, i], "k", lw=1.4, label="controller, true input")
        b.plot(t, main.F_disp[:, i], lw=0.9, color=COLORS.get(main.estimator),
               label=f"controller, {main.estimator} estimate")
        b.set_ylabel(f"$F_{{out,{name}}}$ [N]")
        b.set_title(f"({'efg'[i]}) controller output, {name}", fontsize=9, loc="left")
        c = ax[2, i]
        c.plot(t, np.abs(main.tau_cmd[:, i]), "k", lw=1.2, label="asked |τ|")
        c.plot(t, np.abs(main.tau_brake[:, i]), lw=0.9, color="tab:red",
               label="applied |τ|" + (" (uncompensated)" if main.scenario.hysteresis else ""))
        if main_c is not None:
            c.plot(t, np.abs(main_c.tau_brake[:, i]), lw=0.9, color="tab:green",
                   label="applied |τ| (compensated)")
        c.set_ylabel(rf"$|\tau_{i + 1}|$ [N·m]")
        c.set_title(f"({'ijk'[i]}) brake {i + 1} torque", fontsize=9, loc="left")
    for r in plain + comp:
        lab = r.estimator + (" comp." if r.compensated else "")
        ls = "--" if r.compensated else "-"
        ax[3, 0].plot(t, direction_error_deg(r.F_true, r.F_hat), lw=0.7, ls=ls,
                      color=COLORS.get(r.estimator), label=lab)
        ax[3, 1].plot(t, magnitude_error_pct(r.F_true, r.F_hat), lw=0.7, ls=ls,
                      color=COLORS.get(r.estimator), label=lab)
    tmax = float(np.max(np.abs(main.tau_cmd))) or 1.0
    for r in [main] + ([main_c] if main_c else []):
        err = (np.abs(r.tau_brake) - np.abs(r.tau_cmd)).mean(axis=1) / tmax
        ax[3, 2].plot(t, err, lw=0.8, color="tab:green" if r.compensated else "tab:red",
                      label="compensated" if r.compensated else "uncompensated")
    ax[3, 0].set_ylabel("direction error [deg]")
    ax[3, 0].set_title("(d) angle between $F_{in}$ and $\\hat F$", fontsize=9, loc="left")
    ax[3, 1].set_ylabel("magnitude error [%]")
    ax[3, 1].set_title("(h) magnitude error", fontsize=9, loc="left")
    ax[3, 2].set_ylabel("(|τ applied| − |τ asked|) / max [–]")
    ax[3, 2].set_title("(l) normalised brake torque error (mean of 3)", fontsize=9, loc="left")
    ax[3, 0].set_ylim(0, max(1.0, 1.5 * max(np.nanpercentile(direction_error_deg(r.F_true, r.F_hat), 95)
                                            for r in plain)))
    ax[3, 1].set_ylim(0, max(1.0, 1.5 * max(np.nanpercentile(magnitude_error_pct(r.F_true, r.F_hat), 95)
                                            for r in plain)))
    for a in ax[3]:
        a.set_xlabel("time [s]")
    for a, ncol in ((ax[0, 0], 2), (ax[1, 0], 1), (ax[2, 0], 1), (ax[3, 0], 2), (ax[3, 2], 1)):
        a.legend(fontsize=7, ncol=ncol, loc="upper right")
    return _finish(fig, ax, r0, path, dpi=100)


def plot_bus_run(t, F_true, F_hat, F_d, scn, estimator: str, path: str | Path) -> Path:
    """A run through the bus (daemon telemetry): force components true vs estimated, desired
    force, direction and magnitude error."""
    path = Path(path)
    fig, ax = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    for i, name in enumerate("xyz"):
        ax[i].plot(t, F_true[:, i], "k", lw=1.5, label="true (TRUTH frame)")
        ax[i].plot(t, F_hat[:, i], color=COLORS.get(estimator), lw=0.9, label=f"{estimator} estimate")
        if np.any(F_d[:, i]):
            ax[i].plot(t, F_d[:, i], color="0.6", ls="--", lw=1.0, label="desired")
        ax[i].set_ylabel(f"$F_{name}$ [N]")
    d = direction_error_deg(F_true, F_hat)
    m = magnitude_error_pct(F_true, F_hat)
    ax[3].plot(t, d, color=COLORS.get(estimator), lw=0.8)
    ax[3].set_ylabel("direction error [deg]")
    ax[3].set_ylim(0, max(1.0, 1.5 * float(np.nanpercentile(d, 95))))
    ax[4].plot(t, m, color=COLORS.get(estimator), lw=0.8)
    ax[4].set_ylabel("magnitude error [%]")
    ax[4].set_ylim(0, max(1.0, 1.5 * float(np.nanpercentile(m, 95))))
    ax[4].set_xlabel("device time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"Scenario {scn.id} through the bus: {scn.name}\n(14-bit encoders + Kalman, daemon + "
                 "emulator in lockstep)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
