"""Figures like the paper's Fig. 4: force and joint torque, true vs estimated, and the errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from estimator.metrics import direction_error_deg, magnitude_error_pct  # noqa: E402

COLORS = {"ndo": "tab:orange", "ndo_best": "tab:green", "momentum": "tab:blue"}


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
    for a in ax.flat:
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, ncol=4, loc="upper right")
    scn = r0.scenario
    fig.suptitle(f"Scenario {scn.id}: {scn.name} (ideal sensing, 1 kHz)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
