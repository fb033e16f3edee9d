"""Table 3 metrics: direction and magnitude error between the true force F_in and F̂.

Rules (stated once, used everywhere):

* Samples where ‖F_in‖ < ``min_force_frac`` × max‖F_in‖ of the run (default 1 %) are excluded
  from both errors: direction is undefined at zero force and the relative magnitude error is a
  division by ~0.
* Direction error: the angle acos(F_in·F̂ / (‖F_in‖ ‖F̂‖)) in degrees; a sample with ‖F̂‖ = 0
  counts as 90°.
* Magnitude error: |‖F̂‖ − ‖F_in‖| / ‖F_in‖ in percent.
* "All samples" keeps the samples right at and after a square-wave edge; "edges excluded" drops
  the samples with edge ≤ t < edge + window (the observer's transient after a jump it cannot
  see coming). The paper's Table 3 is compared with "all samples".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def direction_error_deg(F_true: np.ndarray, F_hat: np.ndarray) -> np.ndarray:
    F_true = np.atleast_2d(np.asarray(F_true, float))
    F_hat = np.atleast_2d(np.asarray(F_hat, float))
    nt = np.linalg.norm(F_true, axis=1)
    nh = np.linalg.norm(F_hat, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", F_true, F_hat) / (nt * nh)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.where(nh > 0, ang, 90.0)


def magnitude_error_pct(F_true: np.ndarray, F_hat: np.ndarray) -> np.ndarray:
    nt = np.linalg.norm(np.atleast_2d(F_true), axis=1)
    nh = np.linalg.norm(np.atleast_2d(F_hat), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 100.0 * np.abs(nh - nt) / nt


def valid_mask(
    t: np.ndarray,
    F_true: np.ndarray,
    edges: Sequence[float] = (),
    edge_window: float = 0.0,
    min_force_frac: float = 0.01,
) -> np.ndarray:
    nt = np.linalg.norm(np.atleast_2d(F_true), axis=1)
    mask = nt >= min_force_frac * (nt.max() if nt.size else 0.0)
    mask &= nt > 0
    t = np.asarray(t, float)
    for e in edges:
        mask &= ~((t >= e - 1e-9) & (t < e + edge_window - 1e-9))
    return mask


def table3(
    t: np.ndarray,
    F_true: np.ndarray,
    F_hat: np.ndarray,
    edges: Sequence[float] = (),
    edge_window: float = 0.0,
    min_force_frac: float = 0.01,
) -> dict[str, float]:
    """Mean and max direction error [deg] and mean magnitude error [%] over valid samples."""
    mask = valid_mask(t, F_true, edges, edge_window, min_force_frac)
    if not mask.any():
        raise ValueError("no valid samples: the true force is zero everywhere")
    d = direction_error_deg(F_true[mask], F_hat[mask])
    m = magnitude_error_pct(F_true[mask], F_hat[mask])
    return {
        "mean_direction_error_deg": float(d.mean()),
        "max_direction_error_deg": float(d.max()),
        "mean_magnitude_error_pct": float(m.mean()),
        "samples": int(mask.sum()),
    }


def confidence(
    t: np.ndarray,
    F_true: np.ndarray,
    F_hat: np.ndarray,
    F_std: np.ndarray,
    held: np.ndarray | None = None,
    min_force_frac: float = 0.01,
) -> dict:
    """How honest a reported standard deviation is, over the valid samples (the rules above):

    * ``coverage_2sigma``: the share of samples × components with |F_in − F̂| ≤ 2 σ (a Gaussian
      error with the right σ: 95.4 %), and per component (``coverage_xyz``);
    * with ``held`` (per sample, the joints taken as held): the share of samples with any joint held
      and the mean error norm ‖F_in − F̂‖ [N] on those samples and on the others (None: no such sample).
    """
    mask = valid_mask(t, F_true, min_force_frac=min_force_frac)
    err = np.abs(np.asarray(F_true) - np.asarray(F_hat))[mask]
    inside = err <= 2.0 * np.asarray(F_std)[mask]
    out: dict = {"coverage_2sigma": float(inside.mean()),
                 "coverage_xyz": [float(v) for v in inside.mean(axis=0)]}
    if held is not None:
        h = np.asarray(held, bool)[mask].any(axis=1)
        e = np.linalg.norm(err, axis=1)
        out["held_share"] = float(h.mean())
        out["error_held_N"] = float(e[h].mean()) if h.any() else None
        out["error_other_N"] = float(e[~h].mean()) if (~h).any() else None
    return out
