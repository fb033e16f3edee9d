"""tools/tune/calib.py: the per-mode rule reduces to the two-parameter rule it generalises."""

from __future__ import annotations

import numpy as np

from tools.tune.calib import coverage, coverage_per_mode


def _record(rng: np.random.Generator, n: int = 400, r: int = 3, mu: np.ndarray | None = None) -> dict:
    """A record as ``calib.record`` makes it, from random modes: the mixture's ``a`` is computed
    independently, as diag(Jᵀ Σ_j μ_j (P_j + (τ_j − τ̂)(τ_j − τ̂)ᵀ) J) with τ̂ = Σ μ_j τ_j."""
    mu = rng.dirichlet(np.ones(r), size=n) if mu is None else mu
    J = rng.normal(size=(n, 3, 3)) * 10.0
    L = rng.normal(size=(n, r, 3, 3)) * 1e-3
    P = L @ np.swapaxes(L, -1, -2)  # per-mode torque covariances, SPD
    tau_j = rng.normal(size=(n, r, 3)) * 1e-2
    tau = np.einsum("nj,nja->na", mu, tau_j)
    d = tau_j - tau[:, None, :]
    C = np.einsum("nj,njab->nab", mu, P + d[..., :, None] * d[..., None, :])
    a = np.einsum("nij,nik,nkj->nj", J, C, J)
    aj = np.einsum("nil,njik,nkl->njl", J, P, J)
    sj = np.einsum("nil,nji->njl", J, d) ** 2
    u2 = rng.uniform(0, 1e-4, size=(n, 3))
    b = np.einsum("nij,ni,nij->nj", J, u2, J)
    c = np.zeros((n, 3))
    err = np.abs(rng.normal(size=(n, 3))) * np.sqrt(a + 0.01 * b)
    return {"err": err, "a": a, "b": b, "c": c, "mu": mu, "aj": aj, "sj": sj, "compensated": False}


def test_equal_scales_give_the_two_parameter_rule() -> None:
    rng = np.random.default_rng(5)
    r = _record(rng)
    for s, k in ((0.9, 0.15), (0.5, 0.0), (1.2, 0.4)):
        assert coverage_per_mode(r, (s, s, s), s, 0.0, k) == coverage(r, s, k)
        # κ with compensation is the one used for a compensated host
        assert coverage_per_mode({**r, "compensated": True}, (s, s, s), s, k, 9.9) == coverage(r, s, k)


def test_a_mode_scale_acts_only_where_that_mode_carries_the_weight() -> None:
    rng = np.random.default_rng(6)
    mu = np.zeros((400, 3))
    mu[:, 0] = 1.0  # mode 0 alone: τ̂ = τ_0, so the others' scales and the spread's do not matter
    r = _record(rng, mu=mu)
    base = coverage_per_mode(r, (1.0, 1.0, 1.0), 1.0, 0.0, 0.0)
    assert base == coverage(r, 1.0, 0.0)
    assert coverage_per_mode(r, (1.0, 0.01, 5.0), 0.01, 0.0, 0.0) == base
    assert coverage_per_mode(r, (0.3, 1.0, 1.0), 1.0, 0.0, 0.0) < base
