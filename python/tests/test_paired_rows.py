"""scripts/analysis/paired_rows.py (the paired row comparison of results/reference/ablation_report.md)
on a synthetic sweep folder whose episode outcomes are known."""

import importlib.util
import json
import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = importlib.util.spec_from_file_location(
    "paired_rows", os.path.join(REPO, "scripts", "analysis", "paired_rows.py"))
pr = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(pr)


def write_cell(root, task, variant, seed, successes):
    d = root / task / variant / "demos100" / f"seed{seed}"
    d.mkdir(parents=True)
    eps = [{"seed": 100000 + i, "success": s} for i, s in enumerate(successes)]
    (d / "eval_info.json").write_text(json.dumps({"per_episode": eps}))


def test_exact_mcnemar_matches_the_binomial_tail():
    assert pr.mcnemar_p(0, 0) == 1.0
    # 5 discordant pairs, all one way: 2 * (1/2)^5.
    assert pr.mcnemar_p(5, 0) == pytest.approx(0.0625)
    assert pr.mcnemar_p(0, 5) == pytest.approx(0.0625)
    # 3 vs 1 of 4: 2 * (1 + 4) / 16.
    assert pr.mcnemar_p(3, 1) == pytest.approx(0.625)
    assert pr.mcnemar_p(2, 2) == 1.0


def test_rows_pair_by_task_seed_and_episode(tmp_path):
    write_cell(tmp_path, "a-v0", "DTE", 0, [True, True, True, False])
    write_cell(tmp_path, "a-v0", "RAND", 0, [False, True, False, False])
    write_cell(tmp_path, "b-v0", "DTE", 0, [True, False])
    write_cell(tmp_path, "b-v0", "RAND", 0, [True, True])
    # A cell only one row has is left out, and said so.
    write_cell(tmp_path, "b-v0", "DTE", 1, [True])
    lines = pr.compare(str(tmp_path), "DTE", "RAND")
    assert lines[0] == "DTE vs RAND (6 paired episodes, 1 unpaired left out):"
    a = next(line for line in lines if line.strip().startswith("a-v0"))
    assert "DTE  75.0%" in a and "RAND  25.0%" in a and "DTE-only   2" in a and "RAND-only   0" in a
    pooled = lines[-1]
    assert pooled.strip().startswith("pooled") and "n    6" in pooled
    assert "DTE-only   2  RAND-only   1" in pooled and "p = 1" in pooled


def test_a_missing_variant_is_named(tmp_path):
    write_cell(tmp_path, "a-v0", "DTE", 0, [True])
    with pytest.raises(SystemExit, match="no evaluations of variant 'INV'"):
        pr.compare(str(tmp_path), "DTE", "INV")
    with pytest.raises(SystemExit, match="is not a sweep output folder"):
        pr.main([str(tmp_path / "nope"), "DTE", "INV"])
