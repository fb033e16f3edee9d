"""The fast row-count Preisach state is exactly the relay grid (reference: relay matrix update)."""

import numpy as np
import pytest

from estimator import preisach as pr


def random_mu(rng, n, sparsity=0.3):
    mu = rng.random((n, n)) * (rng.random((n, n)) > sparsity)
    return np.tril(mu)


def reference_run(mu, useq):
    """Relay-matrix simulation of one channel: states and outputs."""
    n = mu.shape[0]
    S = np.zeros((n, n), dtype=np.uint8)
    states, ys = [], []
    for u in useq:
        S = pr.relay_update(S, u)
        states.append(S)
        ys.append(pr.relay_output(S, mu))
    return np.array(states), np.array(ys)


def input_sequence(rng, n, T):
    u = rng.random(T)
    # exact threshold hits and repeats: the boundary cases of the strict inequalities
    hits = rng.random(T) < 0.3
    u[hits] = pr.grid_levels(n)[rng.integers(0, n, hits.sum())]
    rep = np.flatnonzero(rng.random(T) < 0.1)
    u[rep[rep > 0]] = u[rep[rep > 0] - 1]
    u[rng.random(T) < 0.05] = 0.0
    u[rng.random(T) < 0.05] = 1.0
    return u


@pytest.mark.parametrize("n,seed", [(2, 0), (5, 1), (20, 2), (23, 3)])
def test_row_counts_equal_relay_grid(n, seed):
    rng = np.random.default_rng(seed)
    B, T = 3, 600
    mus = np.stack([random_mu(rng, n) for _ in range(B)])
    offs = rng.random(B)
    model = pr.Preisach(mus, offs)
    U = np.stack([input_sequence(rng, n, T) for _ in range(B)], axis=1)
    # step() one sample at a time and simulate() over the whole sequence
    st = model.init()
    step_states, step_y = [], []
    for t in range(T):
        st, y = model.step(st, U[t])
        step_states.append(model.relays(st))
        step_y.append(y)
        np.testing.assert_allclose(model.output(st), y, rtol=0, atol=1e-12)
    _, ysim, counts = model.simulate(U, keep_states=True)
    for b in range(B):
        S_ref, y_ref = reference_run(mus[b], U[:, b])
        assert np.array_equal(np.array(step_states)[:, b], S_ref)
        np.testing.assert_allclose(np.array(step_y)[:, b], y_ref + offs[b], rtol=0, atol=1e-10)
        np.testing.assert_allclose(ysim[:, b], y_ref + offs[b], rtol=0, atol=1e-10)
        assert np.array_equal(model.relays(counts[:, b]), S_ref)


def test_regressor_matches_relays():
    rng = np.random.default_rng(7)
    n = 9
    mu = random_mu(rng, n)
    model = pr.Preisach(mu)
    u = input_sequence(rng, n, 200)
    _, y, counts = model.simulate(u, keep_states=True)
    phi = pr.counts_to_regressor(counts[:, 0])
    w = mu[np.tril_indices(n)]
    np.testing.assert_allclose(phi @ w, y[:, 0], atol=1e-12)
    np.testing.assert_array_equal(pr.tril_to_matrix(w, n), mu)


def test_step_does_not_modify_state():
    model = pr.Preisach(np.tril(np.ones((6, 6))), batch=3)
    s0 = model.init()
    s1, _ = model.step(s0, (0.9, 0.5, 0.2))
    assert not s0.any() and s1.any()


@pytest.mark.parametrize("bad", [np.ones((4, 4)), -np.tril(np.ones((4, 4))), np.full((4, 4), np.nan),
                                 np.ones((4, 5))])
def test_bad_weights_rejected(bad):
    with pytest.raises(ValueError):
        pr.Preisach(bad)


def test_bad_input_rejected():
    model = pr.Preisach(np.tril(np.ones((4, 4))))
    with pytest.raises(ValueError, match="finite"):
        model.step(model.init(), np.nan)
    with pytest.raises(ValueError):
        model.simulate(np.zeros((10, 2)))
