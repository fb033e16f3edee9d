"""Preisach properties: rate independence, wiping-out, congruency of minor loops, monotone branches,
and the bisection inverse against a brute-force scan with the relay-matrix reference."""

import numpy as np
import pytest

from estimator import preisach as pr

N = 24


@pytest.fixture(params=[0, 1, 2])
def model(request):
    rng = np.random.default_rng(request.param)
    mu = np.tril(rng.random((N, N)) * (rng.random((N, N)) > 0.4))
    return pr.Preisach(mu, offset=rng.random())


def path(extrema, per_segment):
    """Piecewise-linear input through the extrema, per_segment(k) -> interior fractions in (0, 1)."""
    out = [extrema[0]]
    for k, (a, b) in enumerate(zip(extrema[:-1], extrema[1:], strict=True)):
        f = np.sort(per_segment(k))
        out.extend(a + (b - a) * f)
        out.append(b)
    return np.array(out)


def run(model, u, state=None):
    return model.simulate(u, state)[:2]


# --- rate independence --------------------------------------------------------------------------


def test_rate_independence(model):
    rng = np.random.default_rng(11)
    ext = [0.0, 0.83, 0.21, 0.66, 0.37, 0.95, 0.05, 0.5]
    coarse_f = [np.linspace(0, 1, 6)[1:-1] for _ in ext[:-1]]
    coarse = path(ext, lambda k: coarse_f[k])
    # the same path, sampled 50× more densely and irregularly (containing the coarse points)
    fine_f = [np.concatenate([coarse_f[k], rng.random(300)]) for k in range(len(ext) - 1)]
    fine = path(ext, lambda k: fine_f[k])
    s_c, y_c = run(model, coarse)
    s_f, y_f = run(model, fine)
    assert np.array_equal(s_c, s_f)
    # positions of the coarse samples inside the fine run (segment by segment)
    idx, base = [0], 0
    for k in range(len(ext) - 1):
        f = np.sort(fine_f[k])
        idx += [base + 1 + int(np.searchsorted(f, c)) for c in coarse_f[k]] + [base + f.size + 1]
        base += f.size + 1
    np.testing.assert_array_equal(fine[idx], coarse)
    np.testing.assert_array_equal(y_c[:, 0], y_f[idx, 0])
    # holding the input (any number of repeated samples) changes nothing
    _, y_h = run(model, np.repeat(coarse, 3))
    np.testing.assert_array_equal(y_h[2::3, 0], y_c[:, 0])


def test_rate_check_catches_a_rate_dependent_model(model):
    # the same comparison fails for the input seen through a first-order lag (a rate-dependent
    # system), so the test above has teeth
    ext = [0.0, 0.83, 0.21, 0.66]
    coarse = path(ext, lambda k: np.linspace(0, 1, 6)[1:-1])
    fine = path(ext, lambda k: np.linspace(0, 1, 301)[1:-1])

    def lagged(u):
        out, x = np.empty_like(u), 0.0
        for i, v in enumerate(u):
            x += 0.3 * (v - x)
            out[i] = x
        return out

    assert not np.array_equal(run(model, lagged(coarse))[0], run(model, lagged(fine))[0])


# --- wiping-out ---------------------------------------------------------------------------------


def test_wiping_out(model):
    dense = lambda k: np.linspace(0, 1, 9)[1:-1]  # noqa: E731
    # a maximum larger than the earlier ones erases them (and the minima between them)
    a, _ = run(model, path([0.0, 0.8, 0.3, 0.6, 0.4, 0.55, 0.45, 0.9], dense))
    b, _ = run(model, path([0.0, 0.9], dense))
    assert np.array_equal(a, b)
    # a smaller minimum erases earlier, larger minima after the last surviving maximum
    c, _ = run(model, path([0.0, 0.95, 0.2, 0.7, 0.35, 0.6, 0.45, 0.1], dense))
    d, _ = run(model, path([0.0, 0.95, 0.1], dense))
    assert np.array_equal(c, d)
    # ... but not a maximum it does not exceed: the memory of 0.8 survives 0.7 (control case)
    e, _ = run(model, path([0.0, 0.8, 0.3, 0.7], dense))
    f, _ = run(model, path([0.0, 0.7], dense))
    assert not np.array_equal(e, f)
    # below every down-threshold all memory is gone
    g, _ = run(model, path([0.0, 0.9, 0.2, 0.7, 0.0], dense))
    assert not g.any()


# --- congruency ---------------------------------------------------------------------------------


def test_minor_loops_congruent(model):
    u1, u2 = 0.3, 0.72
    dense = lambda k: np.linspace(0, 1, 40)[1:-1]  # noqa: E731
    loop = path([u1, u2, u1], dense)
    histories = [[0.0, u2, u1], [0.0, 0.95, 0.1, u2, u1], [0.0, 0.5, 0.2, u2, u1], [0.0, 1.0, 0.0, u2, u1]]
    shapes, levels = [], []
    for h in histories:
        s, _ = run(model, path(h, dense))
        _, y = run(model, loop, s)
        shapes.append(y[:, 0] - y[0, 0])
        levels.append(y[0, 0])
    for sh in shapes[1:]:
        np.testing.assert_allclose(sh, shapes[0], rtol=0, atol=1e-12)
    # the loops sit at different heights (the histories do matter), yet have the same shape
    assert np.ptp(levels) > 1e-3
    # the loop is closed and has non-zero area on this grid
    assert abs(shapes[0][-1]) < 1e-12
    assert np.max(shapes[0]) > 1e-3


# --- monotone branches --------------------------------------------------------------------------


def test_monotone_branches(model):
    rng = np.random.default_rng(5)
    u = np.concatenate([[0.0], rng.random(3000)])
    u = np.repeat(u, rng.integers(1, 3, u.size))  # some held samples
    _, y = run(model, u)
    du, dy = np.diff(u), np.diff(y[:, 0])
    assert np.all(dy[du > 0] >= -1e-12)
    assert np.all(dy[du < 0] <= 1e-12)
    assert np.all(np.abs(dy[du == 0]) <= 1e-12)
    # saturation: u = 1 switches everything on, u = 0 everything off
    s1, y1 = run(model, [0.3, 1.0])
    assert y1[-1, 0] == pytest.approx(model.offset[0] + model.mu.sum())
    s0, y0 = run(model, [0.0], s1)
    assert y0[-1, 0] == pytest.approx(model.offset[0])


# --- inverse ------------------------------------------------------------------------------------


def test_invert_against_brute_force_scan(model):
    rng = np.random.default_rng(9)
    n = model.n
    mu = model.mu[0]
    for _ in range(40):
        hist = np.concatenate([[0.0], rng.random(rng.integers(1, 8))])
        state, _ = run(model, hist)
        S = model.relays(state)[0]
        # the edges' outputs from the relay-matrix reference
        y_edges = np.array([model.offset[0] + pr.relay_output(pr.relay_update(S, m / n), mu)
                            for m in range(n + 1)])
        assert np.all(np.diff(y_edges) >= -1e-12)  # monotone in the trial input
        target = rng.uniform(y_edges[0] - 0.2, y_edges[-1] + 0.2)
        new, u, y = model.invert(state, target)
        u = float(u[0])
        if target <= y_edges[0]:
            assert u == 0.0
        elif target >= y_edges[-1]:
            assert u == 1.0
        else:
            m = int(np.flatnonzero(y_edges <= target).max())
            assert m / n <= u <= (m + 1) / n
            # interpolated inside the cell where the staircase passes the target
            frac = (target - y_edges[m]) / (y_edges[m + 1] - y_edges[m])
            assert u == pytest.approx((m + frac) / n, abs=1e-12)
        # committed state is the update with that input
        np.testing.assert_array_equal(model.relays(new)[0], pr.relay_update(S, u))
        assert y[0] == pytest.approx(model.offset[0] + pr.relay_output(pr.relay_update(S, u), mu))
