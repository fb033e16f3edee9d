"""The compiled kernels equal the readable pure-Python reference: the report's rows with numba
(this process) and with ``NUMBA_DISABLE_JIT=1`` (a child process: the same source run as plain
Python) agree to 1e-9 relative, for every estimator, both sensings, and the scenarios with brakes,
stick–slip and the hysteresis inverse. Short runs (pure Python is slow), every code path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DURATION = 0.15  # s of each scenario: past the brake node's boot, with the brakes acting

SCRIPT = r"""
import json, sys
from estimator.registry import NAMES
from estimator.scenario import paper_scenarios
from estimator.sensing import Sensing
from estimator.metrics import table3
from firmware_sim.offline import run_scenario
S = paper_scenarios()
rows = {}
shard, shards = map(int, sys.argv[2:4])
k = -1
for sid in (1, 4, 6):
    scn = S[sid].with_(duration=float(sys.argv[1]))
    for sensing in (Sensing(), Sensing("encoder_kalman", 14)):
        for est in NAMES:
            for comp in ((False, True) if scn.hysteresis else (False,)):
                k += 1
                if k % shards != shard:
                    continue
                r = run_scenario(scn, est, sensing=sensing, compensated=comp)
                m = table3(r.t, r.F_true, r.F_hat)
                key = f"S{sid}/{est}/{sensing.kind}/{comp}"
                rows[key] = [m["mean_direction_error_deg"], m["mean_magnitude_error_pct"],
                             float(r.F_hat.sum()), float(r.tau_cmd.sum()), float(r.x.sum())]
print(json.dumps(rows))
"""


SHARDS = 2  # the reference's rows split over this many children (this machine has 2 cores)


def _start(env_extra: dict, shard: int = 0, shards: int = 1) -> subprocess.Popen:
    env = {**os.environ, **env_extra}
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(DURATION), str(shard), str(shards)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(p: subprocess.Popen) -> dict:
    out, err = p.communicate(timeout=1800)
    assert p.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_compiled_kernels_equal_the_pure_python_reference():
    # the pure-Python reference is the slow side (~2 min alone): its rows in shards, side by side
    procs = [_start({})] + [_start({"NUMBA_DISABLE_JIT": "1"}, k, SHARDS) for k in range(SHARDS)]
    try:
        jit = _rows(procs[0])
        ref = {k: v for p in procs[1:] for k, v in _rows(p).items()}
    finally:
        for p in procs:
            p.kill()
    assert jit.keys() == ref.keys() and len(jit) >= 30
    worst = {}
    for key, a in jit.items():
        for x, y in zip(a, ref[key], strict=True):
            rel = abs(x - y) / max(abs(y), 1e-12)
            worst[key] = max(worst.get(key, 0.0), rel)
    assert max(worst.values()) <= 1e-9, sorted(worst.items(), key=lambda kv: -kv[1])[:5]
