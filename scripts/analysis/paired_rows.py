"""Paired comparison of two rows (variants) of a finished sweep, episode by episode.

Rows that evaluate the same tasks, demo counts and training seeds on the same held-out
episode seeds (every sweep does: seeds 100000 + i) can be compared pairwise: episode i of row A
against episode i of row B. For each task, and pooled over the tasks, this prints the successes
of both rows, the discordant pairs (solved by A only / by B only) and the exact two-sided
McNemar p-value (binomial test of the discordant pairs at 1/2), the test
results/reference/ablation_report.md uses for "confirmed / refuted / inside noise".

Reads `DIR/<task>/<variant dir>/demos<N>/seed<S>/eval_info.json` (`per_episode[].seed`,
`.success`); the variant dirs are the sweep's (labels with unsafe characters replaced, as in
`segbench sweep --dry-run`'s output). Standard library only:
    python3 scripts/analysis/paired_rows.py results/ablation_report SegDiff RAND [more pairs: A B ...]
"""

import glob
import json
import math
import os
import sys


def outcomes(sweep_dir, variant):
    """{(task, demos, seed, episode seed): success} of one variant."""
    out = {}
    pattern = os.path.join(sweep_dir, "*", variant, "demos*", "seed*", "eval_info.json")
    for path in sorted(glob.glob(pattern)):
        parts = path.split(os.sep)
        task, demos, seed = parts[-5], parts[-3], parts[-2]
        with open(path) as f:
            info = json.load(f)
        for ep in info["per_episode"]:
            out[(task, demos, seed, ep["seed"])] = bool(ep["success"])
    if not out:
        raise SystemExit(f"no evaluations of variant {variant!r} under {sweep_dir} (looked for {pattern})")
    return out


def mcnemar_p(a_only, b_only):
    """Exact two-sided McNemar p-value: P(|X - n/2| >= |a_only - n/2|), X ~ Bin(n, 1/2)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def compare(sweep_dir, a, b):
    """Lines of the comparison of variant `a` with variant `b`."""
    oa, ob = outcomes(sweep_dir, a), outcomes(sweep_dir, b)
    keys = sorted(set(oa) & set(ob))
    if not keys:
        raise SystemExit(f"{a!r} and {b!r} share no (task, demos, seed, episode) cell")
    missing = len(set(oa) ^ set(ob))
    lines = [f"{a} vs {b} ({len(keys)} paired episodes{f', {missing} unpaired left out' if missing else ''}):"]
    tasks = sorted({k[0] for k in keys})
    for task in tasks + [None]:
        ks = [k for k in keys if task is None or k[0] == task]
        sa = sum(oa[k] for k in ks)
        sb = sum(ob[k] for k in ks)
        a_only = sum(oa[k] and not ob[k] for k in ks)
        b_only = sum(ob[k] and not oa[k] for k in ks)
        lines.append("  %-12s n %4d  %s %5.1f%%  %s %5.1f%%  %s-only %3d  %s-only %3d  exact McNemar p = %.3g" % (
            task or "pooled", len(ks), a, 100.0 * sa / len(ks), b, 100.0 * sb / len(ks), a, a_only, b, b_only,
            mcnemar_p(a_only, b_only)))
    return lines


def main(argv):
    if len(argv) < 3 or len(argv) % 2 == 0:
        raise SystemExit("usage: paired_rows.py SWEEP_DIR VARIANT_A VARIANT_B [VARIANT_A VARIANT_B ...]")
    if not os.path.isdir(argv[0]):
        raise SystemExit(f"{argv[0]!r} is not a sweep output folder")
    for i in range(1, len(argv), 2):
        print("\n".join(compare(argv[0], argv[i], argv[i + 1])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
