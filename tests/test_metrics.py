import numpy as np
import pytest

from estimator.metrics import direction_error_deg, magnitude_error_pct, table3, valid_mask


def test_hand_made_vectors():
    F = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0], [1.0, 1.0, 0]])
    Fh = np.array([[1.0, 1.0, 0], [0, -2.0, 0], [0, 0, 1.5], [2.0, 2.0, 0]])
    assert np.allclose(direction_error_deg(F, Fh), [45.0, 180.0, 0.0, 0.0], atol=1e-5)
    assert np.allclose(magnitude_error_pct(F, Fh), [100 * (2**0.5 - 1), 0.0, 50.0, 100.0])
    m = table3(np.arange(4) * 1e-3, F, Fh)
    assert m["mean_direction_error_deg"] == pytest.approx(225 / 4)
    assert m["max_direction_error_deg"] == pytest.approx(180.0)


def test_zero_estimate_counts_as_90_degrees():
    assert direction_error_deg([[1.0, 0, 0]], [[0.0, 0, 0]])[0] == 90.0


def test_near_zero_true_force_is_excluded():
    F = np.array([[1.0, 0, 0], [1e-4, 0, 0], [0, 0, 0]])
    Fh = np.array([[1.0, 0, 0], [0, 1.0, 0], [1, 0, 0]])
    assert valid_mask(np.arange(3) * 1e-3, F).tolist() == [True, False, False]
    assert table3(np.arange(3) * 1e-3, F, Fh)["mean_direction_error_deg"] == 0.0


def test_edge_window_excludes_samples_after_edges():
    t = np.arange(10) * 0.01
    F = np.ones((10, 3))
    mask = valid_mask(t, F, edges=[0.02], edge_window=0.03)
    assert mask.tolist() == [True, True, False, False, False, True, True, True, True, True]


def test_no_valid_sample_is_an_error():
    with pytest.raises(ValueError, match="no valid samples"):
        table3(np.zeros(2), np.zeros((2, 3)), np.ones((2, 3)))
