"""Grasp and peg alignment on robosuite Square: demonstrations against traced evaluation episodes.

Square fails or succeeds at the grasp: the fingers must close across the nut's handle, so the
hand's yaw must equal the nut's modulo pi (the gripper is symmetric) and the grip site must sit
on the handle's line. This script measures both at the first step whose gripper command closes
(> 0.5): in every demonstration of a dataset (segbench's robomimic-layout HDF5) and in every
traced episode (``segbench eval --trace N``: ``traces/episode_*.json.gz``, schema
``segbench.trace`` version 1), and prints one summary line per source plus the per-episode
rows, split by the nut's yaw: for ``|nut yaw| > 90 deg`` the expert's hand yaw is the nut's
minus / plus pi (the wrist window, scripts/segbench_py/experts.py), so a policy there must have
learnt where the hand's yaw wraps.

Second, for each traced episode that lifts the nut (its centre more than 5 cm above the rest
height), where the lifted nut comes closest to the square peg: the horizontal distance and the
nut's yaw error modulo pi/2 (the square nut fits the peg in four ways; it must be within a few
degrees to slide down). A missed grasp shows in the first measure, a nut held askew in the second.
Third, per traced episode, the grasp attempts: runs of at least 5 consecutive closing commands
(a policy that misses re-opens and tries again).

Observation fields used (Square's ``object``, robosuite's object-state, 14 numbers; the offsets
were checked against the expert's plan: at its grasps [0] is -0.062 or +0.062 and [1] is 0):
``object[0:3]`` the nut's position in the hand's frame, ``object[3:7]`` the nut's orientation
relative to the hand (xyzw), ``object[7:10]`` the nut's position, ``object[10:14]`` its
orientation (xyzw). The trace's ``obs`` vector holds the layout's fields in order, so
``object`` starts at index 9 (eef_pos 3, eef_quat 4, gripper_qpos 2).

Run with the venv's python (numpy, h5py):
    .venv/bin/python scripts/analysis/square_grasp.py --demos DATA.hdf5 --traces DIR/traces [...]
"""

import argparse
import glob
import gzip
import json
import math
import os
import sys

# Index of the `object` field in a Square observation vector (after eef_pos, eef_quat,
# gripper_qpos).
OBJECT_START = 9
# Gripper command above which a step counts as closing (commands are 0 open .. 1 closed).
CLOSE = 0.5
# A grasp counts as aligned within this yaw error (deg) and lateral offset (m): the handle is
# ~2 cm wide and the fingers clear it by a few mm, so the tolerance is generous.
ALIGNED_YAW_DEG = 15.0
ALIGNED_LATERAL_M = 0.01
# robosuite 1.5.2 NutAssemblySquare: the square peg's (fixed) position and the nut's resting
# centre height (table 0.82 m + half thickness 0.01 m); "lifted" is 5 cm above that.
PEG_XY = (0.23, 0.10)
NUT_REST_Z = 0.83
LIFTED_Z = NUT_REST_Z + 0.05
# A grasp attempt: the gripper command stays closed for at least this many steps (shorter
# closed runs are a keypose's command flickering, not a grasp).
ATTEMPT_MIN_STEPS = 5


def grasp_attempts(commands):
    """Runs of at least ATTEMPT_MIN_STEPS consecutive closing commands in a gripper command list."""
    runs, k = 0, 0
    for c in list(commands) + [0.0]:
        if c > CLOSE:
            k += 1
        else:
            runs += k >= ATTEMPT_MIN_STEPS
            k = 0
    return runs


def quat_yaw(q):
    """Yaw (rad) about z of an xyzw quaternion."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def grasp_errors(obj):
    """(yaw error deg in [0, 90], lateral offset m, nut yaw deg) of one `object` vector."""
    rel = quat_yaw(obj[3:7])
    # Modulo pi: a hand turned by pi holds the handle the same way.
    err = (rel + math.pi / 2) % math.pi - math.pi / 2
    return abs(math.degrees(err)), abs(obj[1]), math.degrees(quat_yaw(obj[10:14]))


def demo_rows(path):
    """One row per demonstration of a segbench / robomimic-layout dataset."""
    import h5py
    import numpy as np

    rows = []
    with h5py.File(path, "r") as f:
        data = f["data"]
        for name in sorted(data.keys(), key=lambda k: int(k.split("_")[-1])):
            actions = data[name]["actions"][:]
            closing = np.nonzero(actions[:, 7] > CLOSE)[0]
            if len(closing) == 0:
                continue
            obj = data[name]["obs"]["object"][int(closing[0])]
            yaw, lat, nut = grasp_errors([float(v) for v in obj])
            rows.append({"name": name, "yaw_err": yaw, "lateral": lat, "nut_yaw": nut, "success": True})
    return rows


def trace_rows(trace_dir):
    """One row per traced episode that ever closes its gripper (and a count of those that do not)."""
    rows, never = [], 0
    for path in sorted(glob.glob(os.path.join(trace_dir, "episode_*.json.gz"))):
        with gzip.open(path, "rt") as f:
            t = json.load(f)
        if t.get("schema") != "segbench.trace" or t.get("version") != 1:
            raise SystemExit(f"{path}: not a segbench.trace version 1 file")
        fields = [fl["name"] for fl in t["layout"]["fields"]]
        if "object" not in fields:
            raise SystemExit(f"{path}: observation has no `object` field (fields: {fields})")
        step = next((s for s in t["steps"] if s["action"][7] > CLOSE), None)
        if step is None:
            never += 1
            continue
        obj = step["obs"][OBJECT_START:OBJECT_START + 14]
        yaw, lat, nut = grasp_errors(obj)
        rows.append({"name": os.path.basename(path), "yaw_err": yaw, "lateral": lat, "nut_yaw": nut,
                     "success": bool(t["success"]), "t": step["t"], "peg": peg_approach(t["steps"][step["t"]:]),
                     "attempts": grasp_attempts(s["action"][7] for s in t["steps"])})
    return rows, never


def peg_approach(steps):
    """(distance m, nut yaw error deg mod 90) where the lifted nut is nearest the peg, or None.

    `steps` start at the first closing command: the nut is spawned above the table and drops
    in the first steps, which must not count as lifted."""
    best = None
    for s in steps:
        obj = s["obs"][OBJECT_START:OBJECT_START + 14]
        if obj[9] <= LIFTED_Z:
            continue
        d = math.hypot(obj[7] - PEG_XY[0], obj[8] - PEG_XY[1])
        if best is None or d < best[0]:
            e = (math.degrees(quat_yaw(obj[10:14])) + 45.0) % 90.0 - 45.0
            best = (d, abs(e))
    return best


def summary(label, rows, never=0):
    """One line: counts, mean / median yaw error, aligned fraction, split by |nut yaw| <= 90."""
    def part(rs):
        if not rs:
            return "n 0"
        errs = sorted(r["yaw_err"] for r in rs)
        aligned = sum(r["yaw_err"] <= ALIGNED_YAW_DEG and r["lateral"] <= ALIGNED_LATERAL_M for r in rs)
        return "n %d, yaw err mean %.1f median %.1f deg, lateral mean %.1f mm, aligned %d/%d" % (
            len(rs), sum(errs) / len(errs), errs[len(errs) // 2],
            1000 * sum(r["lateral"] for r in rs) / len(rs), aligned, len(rs))
    inner = [r for r in rows if abs(r["nut_yaw"]) <= 90]
    outer = [r for r in rows if abs(r["nut_yaw"]) > 90]
    extra = f", never closed {never}" if never else ""
    lifted = [r["peg"] for r in rows if r.get("peg") is not None]
    near = [p for p in lifted if p[0] <= 0.03]
    peg = ""
    if "peg" in (rows[0] if rows else {}):
        peg = "; lifted the nut %d, brought it within 3 cm of the peg %d (yaw off the peg there: %s deg)" % (
            len(lifted), len(near), ", ".join("%.0f" % p[1] for p in near) or "-")
        peg += "; grasp attempts (closed >= %d steps) per episode mean %.1f" % (
            ATTEMPT_MIN_STEPS, sum(r["attempts"] for r in rows) / len(rows))
    return (f"{label}: all [{part(rows)}]; |nut yaw| <= 90 [{part(inner)}]; > 90 [{part(outer)}]"
            f"; successes {sum(r['success'] for r in rows)}{extra}{peg}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", help="dataset (HDF5) whose demonstrations are the reference")
    ap.add_argument("--traces", nargs="*", default=[], help="traces/ folders of traced evaluations")
    ap.add_argument("--rows", action="store_true", help="also print one row per episode")
    args = ap.parse_args(argv)
    if not args.demos and not args.traces:
        ap.error("give --demos, --traces or both")
    if args.demos:
        rows = demo_rows(args.demos)
        print(summary(f"demos {args.demos}", rows))
    for d in args.traces:
        if not os.path.isdir(d):
            ap.error(f"--traces {d!r} is not a folder")
        rows, never = trace_rows(d)
        print(summary(f"traces {d}", rows, never))
        if args.rows:
            for r in rows:
                peg = "peg: never lifted" if r["peg"] is None else "peg: %.3f m, yaw off %.1f" % r["peg"]
                print("  %s t %3d  nut yaw %7.1f  yaw err %5.1f  lateral %5.1f mm  %s  attempts %d  success %s" % (
                    r["name"], r["t"], r["nut_yaw"], r["yaw_err"], 1000 * r["lateral"], peg, r["attempts"],
                    r["success"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
