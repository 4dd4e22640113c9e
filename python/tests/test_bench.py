"""``python -m segbench.bench``, which ``segbench bench envs`` runs for its Python rows."""

import json
import subprocess
import sys


def test_bench_prints_single_and_vector_rates():
    out = subprocess.run(
        [sys.executable, "-m", "segbench.bench", "--task", "reach_target", "--episodes", "2", "--num-envs", "3"],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.loads(out)
    assert r["task"] == "reach_target-v0"
    for key in ("single", "vector"):
        assert r[key]["steps"] > 0 and r[key]["steps_per_s"] > 0 and r[key]["reset_ms"] >= 0
    assert r["vector"]["num_envs"] == 3 and r["vector"]["steps"] % 3 == 0


def test_bench_rejects_bad_counts():
    run = subprocess.run([sys.executable, "-m", "segbench.bench", "--num-envs", "0"], capture_output=True, text=True)
    assert run.returncode == 2 and "--num-envs 0" in run.stderr
