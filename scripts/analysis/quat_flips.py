"""Sign flips of quaternion observations in segbench / robomimic-layout HDF5 demo files.

``q`` and ``-q`` are one rotation. A quaternion whose scalar part sits near zero (robosuite's
object-to-hand quaternion under a top-down hand: a half turn about a horizontal axis) flips
sign between consecutive frames wherever the simulator canonicalises it (robosuite's
``mat2quat`` keeps the scalar part >= 0). This counts, per 4-value slice, the consecutive frame
pairs of each demo whose dot product is negative (frames whose slice is near zero, such as
robosuite's first observation after a reset, are skipped), and prints the demos with a flip,
flips per demo and the mean |scalar part|. README deviation 10a uses it; the
``normalizer.quat_hemisphere`` option maps such slices to one hemisphere.

Usage (the venv's python): ``python scripts/analysis/quat_flips.py FILE.hdf5 [...]
[--slice object:3 --slice object:10 --slice robot0_eef_quat:0]``; the default slices are the
two quaternions of robosuite's 14-value ``object`` (Can / Square) where the field is that wide,
the first four values of ``object`` otherwise, and ``robot0_eef_quat``.
"""

import argparse

import h5py
import numpy as np


def slices_for(obs, asked):
    """The (field, offset) pairs to check in one demo's observation group."""
    if asked:
        return [(f, int(k)) for f, k in (s.split(":") for s in asked)]
    out = []
    if "object" in obs:
        out += [("object", 3), ("object", 10)] if obs["object"].shape[1] == 14 else [("object", 3)]
    if "robot0_eef_quat" in obs:
        out.append(("robot0_eef_quat", 0))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--slice", action="append", default=[], help="field:offset of a 4-value quaternion")
    args = ap.parse_args()
    for path in args.files:
        with h5py.File(path, "r") as f:
            demos = f["data"]
            names = sorted(demos.keys())
            first = demos[names[0]]["obs"]
            for field, k in slices_for(first, args.slice):
                flipped, flips, w = 0, 0, []
                for name in names:
                    q = demos[name]["obs"][field][:, k : k + 4]
                    q = q[np.linalg.norm(q, axis=1) > 0.5]
                    n = int((np.sum(q[1:] * q[:-1], axis=1) < 0).sum())
                    flipped += n > 0
                    flips += n
                    w.append(float(np.abs(q[:, 3]).mean()))
                print(
                    f"{path}: {field}[{k}..{k + 4}]: {flipped} / {len(names)} demos flip, "
                    f"{flips / len(names):.1f} flips per demo, mean |w| {np.mean(w):.3f}"
                )


if __name__ == "__main__":
    main()
