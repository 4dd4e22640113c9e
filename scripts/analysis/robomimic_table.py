"""Issue 16's RoboMimic table in one place: every method's 30 / 100-demo cells pooled over the
training seeds measured with its current code, and the learning-curve points of the cells whose
targets the profile's 6000 steps miss, beside the paper's number and the issue's target.

The cells were measured over many sessions into separate sweep directories (models are never
committed, so one run directory holding them all does not exist); each committed table's
``cells.csv`` (written by ``segbench table``) records, per cell, the training seeds and each
seed's success rate over 50 held-out episodes. ``SOURCES`` below names, per method, which
committed file supplies which seeds: the runs made with the method's current code (e.g.
SegDiff's seed-0 cells of ``table_mid_all`` predate the keypose-hold fix and are not used;
``segdiff_seeds`` measured seed 0 again). A (method, task, demos, seed) supplied twice, or a
file or row that is missing, is an error naming it, so the table never silently mixes runs.

Pooled rate = successes over all seeds' episodes, Wilson 95% interval on the pooled count
(episodes of one model are not independent of each other's training seed, so the interval
is narrower than a seed-level one; the per-seed rates are printed beside it to show spread).

    python3 scripts/analysis/robomimic_table.py                       # prints the table
    python3 scripts/analysis/robomimic_table.py --out results/reference/robomimic/table_current.md

Standard library only.
"""

import argparse
import csv
import math
import os
import sys
import tempfile

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
REF = os.path.join(ROOT, "results", "reference", "robomimic")

TASKS = ["robosuite_lift-v0", "robosuite_can-v0", "robosuite_square-v0"]
TASK_NAMES = {"robosuite_lift-v0": "Lift", "robosuite_can-v0": "Can", "robosuite_square-v0": "Square"}
# Rows in this order: the five methods at the profile's 6000 steps, then the learning-curve
# points of the cells whose targets the profile misses ("method, N steps": same method,
# same robomimic_mid profile, N training steps).
METHODS = [
    "DP", "DP+AWE", "DP+AWE (hold 8)", "SegDiff", "ACT", "CoA",
    "SegDiff, 12000 steps", "SegDiff (RAND), 12000 steps", "SegDiff, 24000 steps",
    "SegDiff, 48000 steps",
    "DP, 24000 steps", "DP, 48000 steps", "DP+AWE, 12000 steps", "DP+AWE, 24000 steps",
    "DP+AWE (hold 8), 12000 steps", "DP+AWE (hold 8), 24000 steps",
    "CoA, 12000 steps", "CoA, 24000 steps",
]

# (method, cells.csv relative to results/reference/robomimic, variant label in that file,
#  tasks (None = every task in the file), demo counts (None = all), seeds (None = all)).
SOURCES = [
    # DP: seed 0 from sessions 13 / 15 (Lift / Can, then Square), seed 1 from session 22.
    ("DP", "cells_mid_all.csv", "DP", None, None, [0]),
    ("DP", "cells_mid_square.csv", "DP", None, None, [0]),
    ("DP", "seed1/cells.csv", "DP", None, None, [1]),
    # DP+AWE (eps 0.1, each action executed once): seed 0 from sessions 18 / 20 and 25 (Can 30),
    # seed 1 from session 22.
    ("DP+AWE", "lift_columns/cells.csv", "DP+AWE", ["robosuite_lift-v0"], [30], [0]),
    ("DP+AWE", "columns_100/cells.csv", "DP+AWE", None, [100], [0]),
    ("DP+AWE", "columns_30/cells.csv", "DP+AWE", ["robosuite_square-v0"], [30], [0]),
    ("DP+AWE", "awe_can30_seed0/cells.csv", "DP+AWE", ["robosuite_can-v0"], [30], [0]),
    ("DP+AWE", "seed1/cells.csv", "DP+AWE", None, None, [1]),
    # DP+AWE with each action held 8 control steps (the control-step form of the AWE authors'
    # `multiplier: 10` evaluation), the same models as the row above, Lift only: seed 0 from
    # sessions 18 / 20, seed 1 from session 26.
    ("DP+AWE (hold 8)", "lift_columns/cells.csv", "DP+AWE (hold 8)", ["robosuite_lift-v0"], [30], [0]),
    ("DP+AWE (hold 8)", "columns_100/cells.csv", "DP+AWE (hold 8)", ["robosuite_lift-v0"], [100], [0]),
    ("DP+AWE (hold 8)", "seed1/cells.csv", "DP+AWE (hold 8)", None, None, [1]),
    # SegDiff: seeds 0-1 from session 21, seed 2 from session 24 (the current SegDiff code).
    ("SegDiff", "segdiff_seeds/cells.csv", "SegDiff", None, None, [0, 1]),
    ("SegDiff", "segdiff_seed2/cells.csv", "SegDiff", None, None, [2]),
    # ACT (temporal ensembling): sessions 20 (seeds 0-1, seed 2 on the 100-demo Can / Square).
    ("ACT", "act_seeds/cells.csv", "ACT", None, None, None),
    # CoA: seed 0 from session 21, seed 1 from session 22.
    ("CoA", "coa_columns/cells.csv", "CoA", None, None, [0]),
    ("CoA", "seed1/cells.csv", "CoA", None, None, [1]),
    # Learning-curve points (report sections 2f, 2j, 2l): Lift 100 and Square 200 for SegDiff,
    # Square 200 for DP, Lift 30 for DP+AWE and CoA.
    ("SegDiff, 12000 steps", "lift_curve/cells.csv", "SegDiff-12k", None, [100], None),
    ("SegDiff, 24000 steps", "lift_curve/cells.csv", "SegDiff-24k", None, [100], None),
    ("SegDiff, 24000 steps", "square_200/cells.csv", "SegDiff-24k", None, [200], None),
    ("SegDiff, 48000 steps", "square_200_48k/cells.csv", "SegDiff-48k", None, [200], None),
    ("DP, 24000 steps", "square_200/cells.csv", "DP-24k", None, [200], None),
    ("DP, 48000 steps", "square_200_48k/cells.csv", "DP-48k", None, [200], None),
    ("DP+AWE, 12000 steps", "lift_curve/cells.csv", "DP+AWE-12k", None, [30], None),
    ("CoA, 12000 steps", "coa_curve/cells.csv", "CoA-12k", None, [30], None),
    # Session 26 (report section 2m): the 24000-step points of DP+AWE and CoA on Lift 30, and
    # DP+AWE's held actions on its 12000 / 24000-step models.
    ("DP+AWE, 24000 steps", "lift_curve/cells.csv", "DP+AWE-24k", None, [30], None),
    ("DP+AWE (hold 8), 12000 steps", "lift_curve/cells.csv", "DP+AWE-12k (hold 8)", None, [30], None),
    ("DP+AWE (hold 8), 24000 steps", "lift_curve/cells.csv", "DP+AWE-24k (hold 8)", None, [30], None),
    ("CoA, 24000 steps", "coa_curve/cells.csv", "CoA-24k", None, [30], None),
    # SegDiff Can 100 demos at 12000 steps with the current code, seeds 0-2, paper-literal
    # (DTE) and with RAND on the same models; RAND on Lift 100 at 12000 steps (seed 0).
    ("SegDiff, 12000 steps", "can_curve/cells.csv", "SegDiff-12k", None, [100], None),
    ("SegDiff (RAND), 12000 steps", "can_curve/cells.csv", "SegDiff-12k RAND", None, [100], None),
    ("SegDiff (RAND), 12000 steps", "lift_curve/cells.csv", "SegDiff-12k RAND", None, [100], None),
]

# The paper's Tab. "detail_robomimic" (PH human demos with images: a reference, not the same
# experiment); CoA and ACT are not in it.
PAPER = {
    "DP": {"robosuite_lift-v0": {30: 1.00, 100: 1.00, 200: 1.00},
           "robosuite_can-v0": {30: 0.64, 100: 0.93, 200: 0.98},
           "robosuite_square-v0": {30: 0.42, 100: 0.78, 200: 0.94}},
    "DP+AWE": {"robosuite_lift-v0": {30: 1.00, 100: 1.00, 200: 1.00},
               "robosuite_can-v0": {30: 0.62, 100: 0.87, 200: 0.96},
               "robosuite_square-v0": {30: 0.36, 100: 0.77, 200: 0.88}},
    "SegDiff": {"robosuite_lift-v0": {30: 1.00, 100: 1.00, 200: 1.00},
                "robosuite_can-v0": {30: 0.66, 100: 0.92, 200: 0.98},
                "robosuite_square-v0": {30: 0.44, 100: 0.78, 200: 0.92}},
}


def base(method):
    """The method a row measures ("SegDiff, 12000 steps" -> "SegDiff", "DP+AWE (hold 8)" ->
    "DP+AWE": an inference setting of the same method, beside the same paper number)."""
    return method.split(",")[0].split(" (")[0]


def target(method, task, demos):
    """Issue 16's floor for a cell, or None."""
    m = base(method)
    if task == "robosuite_lift-v0" and demos >= 30:
        return 0.98
    if task == "robosuite_can-v0" and demos == 100 and m in ("SegDiff", "DP"):
        return 0.90
    if task == "robosuite_square-v0" and demos == 200 and m in ("SegDiff", "DP"):
        return 0.75
    return None


def wilson(k, n, z=1.96):
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def read_seeds(path, variant, tasks, demos, seeds):
    """(task, demos, seed) -> (successes, episodes) of `variant` in one cells.csv."""
    full = os.path.join(REF, path)
    if not os.path.isfile(full):
        sys.exit(f"robomimic_table: source {full} does not exist (SOURCES names it)")
    out = {}
    with open(full, newline="") as f:
        for row in csv.DictReader(f):
            if row["variant"] != variant or row["task"] == "Avg":
                continue
            task, n_demos = row["task"], int(row["n_demos"])
            if (tasks and task not in tasks) or (demos and n_demos not in demos):
                continue
            row_seeds = [int(s) for s in row["seeds"].split()]
            rates = [float(r) for r in row["per_seed"].split()]
            per_seed = int(row["episodes"]) // len(row_seeds)
            for s, r in zip(row_seeds, rates):
                if seeds is not None and s not in seeds:
                    continue
                out[(task, n_demos, s)] = (round(r * per_seed), per_seed)
    if not out:
        sys.exit(f"robomimic_table: no cells of variant {variant!r} in {full} for tasks {tasks}, "
                 f"demos {demos}, seeds {seeds}")
    return out


def gather():
    cells = {}
    for method, path, variant, tasks, demos, seeds in SOURCES:
        for (task, n, s), v in read_seeds(path, variant, tasks, demos, seeds).items():
            key = (method, task, n)
            if s in cells.setdefault(key, {}):
                sys.exit(f"robomimic_table: {method} {task} {n} demos seed {s} supplied twice "
                         f"(again by {path})")
            cells[key][s] = (v[0], v[1], path)
    return cells


def render(cells):
    lines = [
        "| method | demos | " + " | ".join(TASK_NAMES[t] for t in TASKS) + " |",
        "|---|---:|" + "---:|" * len(TASKS),
    ]
    flat = []
    for m in METHODS:
        for n in sorted({k[2] for k in cells if k[0] == m}):
            row = []
            for t in TASKS:
                seeds = cells.get((m, t, n), {})
                if not seeds:
                    row.append("-")
                    continue
                k = sum(v[0] for v in seeds.values())
                e = sum(v[1] for v in seeds.values())
                lo, hi = wilson(k, e)
                per = " / ".join(f"{100 * seeds[s][0] / seeds[s][1]:.0f}" for s in sorted(seeds))
                cell = f"{100 * k / e:.1f} [{100 * lo:.0f}, {100 * hi:.0f}] ({per})"
                paper = PAPER.get(base(m), {}).get(t, {}).get(n)
                if paper is not None:
                    cell += f" paper {100 * paper:.0f}"
                tg = target(m, t, n)
                if tg is not None:
                    verdict = "met" if k / e >= tg else ("missed" if hi < tg else "inside noise")
                    cell += f", target {100 * tg:.0f}: **{verdict}**"
                row.append(cell)
                flat.append((m, n, t, sorted(seeds), k, e, lo, hi, paper, tg))
            lines.append(f"| {m} | {n} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n", flat


def main():
    global REF
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="write the Markdown table here (atomically) as well as printing it")
    ap.add_argument("--csv", help="write the pooled cells as CSV here (atomically)")
    ap.add_argument("--ref", default=REF,
                    help="the directory SOURCES' paths are relative to (default: the committed "
                         "results/reference/robomimic)")
    a = ap.parse_args()
    REF = a.ref
    cells = gather()
    table, flat = render(cells)
    note = (
        "\nPooled success in percent over the listed training seeds (50 held-out episodes each, "
        "seeds 100000+) [95% Wilson on the pooled count] (per-seed rates, seed order 0, 1, 2; the learning-curve rows are seed 0 unless more are listed); "
        "paper: Tab. detail_robomimic (PH human demos with images, a reference only); target: "
        "issue 16's floor, **met** when the pooled rate reaches it, **missed** when even the "
        "interval's upper end stays below it, else inside noise. Generated by scripts/analysis/robomimic_table.py "
        "from the committed cells.csv files it names.\n"
    )
    sys.stdout.write(table + note)
    for path, text in ((a.out, table + note), (a.csv, None)):
        if not path:
            continue
        if text is None:
            rows = ["method,n_demos,task,seeds,successes,episodes,rate,ci_lo,ci_hi,paper,target"]
            for m, n, t, seeds, k, e, lo, hi, paper, tg in flat:
                rows.append(",".join(str(x) for x in (
                    m, n, t, " ".join(map(str, seeds)), k, e, f"{k / e:.4f}", f"{lo:.4f}",
                    f"{hi:.4f}", "" if paper is None else paper, "" if tg is None else tg)))
            text = "\n".join(rows) + "\n"
        d = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".robomimic_table.")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)


if __name__ == "__main__":
    main()
