"""Discretised (scalar) Preisach hysteresis model on an n × n relay grid, batched over B channels.

Pure numerics, shared by the simulated brake (``firmware_sim.brake``, the truth) and the host's
identified model (``estimator.hysteresis``).

**Grid.** The input is a normalised current u ∈ [0, 1]. Both thresholds take the n levels
``levels[k] = (k + ½)/n``. Relay (k, j) has up-threshold α = levels[k] and down-threshold
β = levels[j] with j ≤ k (α ≥ β, the lower triangle of an n × n matrix; the diagonal holds the
α = β relays, which switch reversibly). Its weight is ``mu[k, j] ≥ 0`` (density × cell area);
entries above the diagonal must be zero.

**Relay rule** (each sample, for the new input u):  S = 1 where u > α,  S = 0 where u < β,
otherwise S is unchanged. Since α ≥ β the two cases never overlap, and for a state reached from
the input history this equals the textbook "rising: switch on α < u / falling: switch off β > u"
rule, so the previous input is not needed. Output y = offset + Σ mu ⊙ S.

**Fast exact state.** In row k (fixed α) the relays that are on are always a prefix j < c[k]:
a relay with a lower β switches off at a lower input, so if (k, j) is on, so is every (k, j' < j).
The state is therefore the vector of row counts c (shape (B, n), 0 ≤ c[k] ≤ k + 1), the update
is ``c[k] = k+1 if u > α_k else min(c[k], #{β ≤ u})`` and the output is
``Σ_k P[k, c[k]]`` with P the row prefix sums of mu (an Everett-function table). This costs O(n)
per channel instead of O(n²) and is *exactly* the relay grid (``relays()`` expands it;
tests/test_preisach_equivalence.py checks it against ``relay_update``/``relay_output``, the
plain relay-matrix reference).

The all-off state (``init()``) is the state after the input has been at 0: an input below the
lowest down-threshold switches every relay off whatever the history (wiping-out).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._jit import njit

# ---------------------------------------------------------------------------------------------
# Reference relay-matrix implementation (the definition; used as the test oracle)


def grid_levels(n: int) -> NDArray[np.float64]:
    """The n threshold levels (k + ½)/n on [0, 1] (cell centres)."""
    if n < 2:
        raise ValueError(f"Preisach grid needs n ≥ 2 thresholds, got {n}")
    return (np.arange(n, dtype=np.float64) + 0.5) / n


def lower_triangle(n: int) -> NDArray[np.bool_]:
    """Mask of the valid relays (α index k ≥ β index j)."""
    return np.tril(np.ones((n, n), dtype=bool))


def relay_update(S: NDArray, u: float) -> NDArray[np.uint8]:
    """Relay-matrix update for one channel: S (n, n) uint8/bool → new S (not in place)."""
    n = S.shape[-1]
    lv = grid_levels(n)
    alpha = lv[:, None]
    beta = lv[None, :]
    new = np.where(u > alpha, 1, np.where(u < beta, 0, S)).astype(np.uint8)
    return new * lower_triangle(n)


def relay_output(S: NDArray, mu: NDArray, offset: float = 0.0) -> float:
    """y = offset + Σ mu ⊙ S for one channel."""
    return float(offset + np.sum(mu * S))


# ---------------------------------------------------------------------------------------------
# Compiled kernels on the row-count state


@njit
def _count_beta_le(levels, u):
    # #{j : levels[j] ≤ u}; levels are sorted ascending (binary search)
    lo, hi = 0, levels.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if levels[mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit
def _update_row(c, u, levels, out):
    # one channel: c, out (n,) int64 (out may alias c)
    n = levels.shape[0]
    m = _count_beta_le(levels, u)
    for k in range(n):
        if u > levels[k]:
            out[k] = k + 1
        else:
            ck = c[k]
            out[k] = ck if ck < m else m


@njit
def _row_output(c, P):
    y = 0.0
    for k in range(c.shape[0]):
        y += P[k, c[k]]
    return y


@njit
def _trial_output(c, u, levels, P):
    # output the channel would have after input u, without changing c
    n = levels.shape[0]
    m = _count_beta_le(levels, u)
    y = 0.0
    for k in range(n):
        if u > levels[k]:
            y += P[k, k + 1]
        else:
            ck = c[k]
            y += P[k, ck if ck < m else m]
    return y


@njit
def step_kernel(c, u, levels, P, offset, out, y):
    """Batched update + output. c, out (B, n) int64 (may alias); u, offset, y (B,)."""
    for b in range(c.shape[0]):
        _update_row(c[b], u[b], levels, out[b])
        y[b] = offset[b] + _row_output(out[b], P[b])


@njit
def simulate_kernel(c, useq, levels, P, offset, counts_out, y_out):
    """Run a whole input sequence useq (T, B); c (B, n) is updated in place.

    counts_out (T, B, n) receives the states (pass a (0, B, n) array to skip), y_out (T, B).
    """
    T = useq.shape[0]
    keep = counts_out.shape[0] == T
    for t in range(T):
        for b in range(c.shape[0]):
            _update_row(c[b], useq[t, b], levels, c[b])
            y_out[t, b] = offset[b] + _row_output(c[b], P[b])
            if keep:
                for k in range(c.shape[1]):
                    counts_out[t, b, k] = c[b, k]


@njit
def invert_kernel(c, target, levels, P, offset, u_out, y_out):
    """Per channel: the input u ∈ [0, 1] whose trial output best meets ``target``; commit it to c.

    The trial output y(u) = offset + Σ mu ⊙ S(update(c, u)) is a non-decreasing step function of
    u (mu ≥ 0) that jumps only at the levels. Bisection over the n + 1 cell edges m/n (which are
    never levels) finds y(m/n) ≤ target < y((m+1)/n); u is then interpolated linearly across
    that cell, which treats the staircase as samples of a smooth loop. y_out gets the model's
    output after committing u.
    """
    n = levels.shape[0]
    for b in range(c.shape[0]):
        cb = c[b]
        Pb = P[b]
        tau = target[b] - offset[b]
        y0 = _trial_output(cb, 0.0, levels, Pb)
        yn = _trial_output(cb, 1.0, levels, Pb)
        if tau <= y0:
            u = 0.0
        elif tau >= yn:
            u = 1.0
        else:
            lo, hi = 0, n  # invariant: y(lo) ≤ tau < y(hi)
            ylo, yhi = y0, yn
            while hi - lo > 1:
                mid = (lo + hi) // 2
                ym = _trial_output(cb, mid / n, levels, Pb)
                if ym <= tau:
                    lo, ylo = mid, ym
                else:
                    hi, yhi = mid, ym
            u = (lo + (tau - ylo) / (yhi - ylo)) / n
        _update_row(cb, u, levels, cb)
        u_out[b] = u
        y_out[b] = offset[b] + _row_output(cb, Pb)


# ---------------------------------------------------------------------------------------------
# Public model


class Preisach:
    """A batch of B Preisach models sharing one n × n grid.

    ``mu``: (n, n) (same density for every channel, ``batch`` copies) or (B, n, n); lower
    triangular, non-negative. ``offset``: scalar or (B,). States are int64 row-count arrays of
    shape (B, n) and are never modified by ``update``/``step`` (they return new arrays).
    """

    def __init__(self, mu: ArrayLike, offset: ArrayLike = 0.0, batch: int = 1) -> None:
        m = np.asarray(mu, dtype=np.float64)
        if m.ndim == 2:
            m = np.broadcast_to(m, (batch,) + m.shape)
        if m.ndim != 3 or m.shape[1] != m.shape[2]:
            raise ValueError(f"mu must have shape (n, n) or (B, n, n), got {np.shape(mu)}")
        n = m.shape[1]
        if not np.all(np.isfinite(m)) or np.any(m < 0):
            raise ValueError("Preisach weights must be finite and non-negative (monotone branches)")
        if np.any(m[:, ~lower_triangle(n)] != 0):
            raise ValueError("Preisach weights above the diagonal (α < β) must be zero")
        self.mu = np.ascontiguousarray(m)
        self.B, self.n = m.shape[0], n
        self.levels = grid_levels(n)
        self.offset = np.ascontiguousarray(np.broadcast_to(np.asarray(offset, float), (self.B,)))
        # P[b, k, c] = Σ_{j<c} mu[b, k, j]
        P = np.zeros((self.B, n, n + 1))
        P[:, :, 1:] = np.cumsum(self.mu, axis=2)
        self.P = P

    # -- state -------------------------------------------------------------------------------
    def init(self) -> NDArray[np.int64]:
        """All relays off (the state after the input has been at 0)."""
        return np.zeros((self.B, self.n), dtype=np.int64)

    def _u(self, u: ArrayLike) -> NDArray[np.float64]:
        a = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=np.float64), (self.B,)))
        if not np.all(np.isfinite(a)):
            raise ValueError(f"Preisach input must be finite, got {u!r}")
        return a

    def step(self, state: NDArray, u: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """New state after input u (scalar or (B,)) and its output y (B,)."""
        out = np.empty_like(state)
        y = np.empty(self.B)
        step_kernel(state, self._u(u), self.levels, self.P, self.offset, out, y)
        return out, y

    def update(self, state: NDArray, u: ArrayLike) -> NDArray[np.int64]:
        return self.step(state, u)[0]

    def output(self, state: NDArray) -> NDArray[np.float64]:
        idx = np.arange(self.n)
        return self.offset + self.P[np.arange(self.B)[:, None], idx[None, :], state].sum(axis=1)

    def relays(self, state: NDArray) -> NDArray[np.uint8]:
        """Expand row counts to the (B, n, n) relay matrix S."""
        return (np.arange(self.n)[None, None, :] < state[:, :, None]).astype(np.uint8)

    def simulate(
        self, useq: ArrayLike, state: NDArray | None = None, keep_states: bool = False
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64] | None]:
        """Run inputs useq ((T,) for every channel, or (T, B)) from ``state`` (default all off).

        Returns (final state, outputs (T, B), states (T, B, n) or None).
        """
        u = np.asarray(useq, dtype=np.float64)
        if u.ndim == 1:
            u = np.repeat(u[:, None], self.B, axis=1)
        if u.ndim != 2 or u.shape[1] != self.B:
            raise ValueError(f"input sequence must be (T,) or (T, {self.B}), got {np.shape(useq)}")
        if not np.all(np.isfinite(u)):
            raise ValueError("Preisach input sequence must be finite")
        u = np.ascontiguousarray(u)
        c = self.init() if state is None else np.array(state, dtype=np.int64)
        T = u.shape[0]
        counts = np.empty((T if keep_states else 0, self.B, self.n), dtype=np.int64)
        y = np.empty((T, self.B))
        simulate_kernel(c, u, self.levels, self.P, self.offset, counts, y)
        return c, y, (counts if keep_states else None)

    def invert(
        self, state: NDArray, target: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Input u (B,) that brings the output to ``target`` from ``state`` (bisection + commit).

        Returns (new state, u, model output after u).
        """
        c = np.array(state, dtype=np.int64)
        u = np.empty(self.B)
        y = np.empty(self.B)
        invert_kernel(c, self._u(target), self.levels, self.P, self.offset, u, y)
        return c, u, y


def counts_to_regressor(counts: NDArray) -> NDArray[np.float64]:
    """Row counts (..., n) → relay states flattened over the lower triangle (..., n(n+1)/2).

    Column order is ``np.tril_indices(n)``; a weight vector in that order maps back with
    ``tril_to_matrix``.
    """
    n = counts.shape[-1]
    k, j = np.tril_indices(n)
    return (j < counts[..., k]).astype(np.float64)


def tril_to_matrix(w: ArrayLike, n: int) -> NDArray[np.float64]:
    """Weights in ``np.tril_indices(n)`` order → lower-triangular (n, n) matrix."""
    w = np.asarray(w, dtype=np.float64)
    if w.shape != (n * (n + 1) // 2,):
        raise ValueError(f"expected {n * (n + 1) // 2} triangle weights for n={n}, got {w.shape}")
    m = np.zeros((n, n))
    m[np.tril_indices(n)] = w
    return m
