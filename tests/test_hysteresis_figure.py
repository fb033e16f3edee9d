"""The Fig. 3(b)-like loop figure is written and its data are a proper hysteresis loop."""

import numpy as np

from estimator.params import PAPER
from tools.report.figures_hysteresis import loop_data, plot_hysteresis_loop


def test_loop_data_shape():
    data = loop_data(rate=0.5)
    i, t = data["major loop"]
    assert i.max() > 0.99 * PAPER.brake_max_current and t.max() > 0.99 * PAPER.brake_max_torque
    # minor loops are closed (same torque at the same end point) and lie inside the major loop
    for name, (mi, mt) in data.items():
        if name == "major loop":
            continue
        assert abs(mt[-1] - mt[0]) < 2e-3 * PAPER.brake_max_torque
        top = int(np.argmax(i))
        lo = np.interp(mi, i[:top], t[:top])
        hi = np.interp(mi, i[top:][::-1], t[top:][::-1])
        assert np.all(mt >= lo - 2e-3) and np.all(mt <= hi + 2e-3)


def test_plot_writes_png(tmp_path):
    p = plot_hysteresis_loop(tmp_path / "fig3b.png")
    head = p.read_bytes()[:8]
    assert head == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 20_000
