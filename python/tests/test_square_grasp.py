"""scripts/analysis/square_grasp.py (the Square grasp-alignment diagnostic of
results/reference/robomimic_report.md) on a synthetic dataset and synthetic traces whose grasp
errors are known by construction."""

import gzip
import importlib.util
import json
import math
import os

import h5py
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = importlib.util.spec_from_file_location(
    "square_grasp", os.path.join(REPO, "scripts", "analysis", "square_grasp.py"))
sg = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(sg)


def yaw_quat(deg):
    """xyzw quaternion of a rotation by `deg` about z."""
    h = math.radians(deg) / 2
    return [0.0, 0.0, math.sin(h), math.cos(h)]


def square_object(nut_yaw, rel_yaw, lateral, sign=1.0, nut_pos=(0.1, 0.2, 0.83)):
    """A 14-number Square `object` vector: nut seen from a hand turned `rel_yaw` from it."""
    return [-0.062, lateral, 0.0] + yaw_quat(rel_yaw) + list(nut_pos) + [sign * v for v in yaw_quat(nut_yaw)]


def write_trace(path, nut_yaw, rel_yaw, lateral, close_at, success=False, steps=6, carry=None):
    """`carry`: (nut position, nut yaw) of one step after the close, the nut lifted."""
    # The first step has the nut where robosuite spawns it, above the rest height.
    obs_spawn = [0.0] * 9 + square_object(nut_yaw, 40.0, 0.05, nut_pos=(0.1, 0.2, 0.89))
    obs_open = [0.0] * 9 + square_object(nut_yaw, 40.0, 0.05)
    obs_close = [0.0] * 9 + square_object(nut_yaw, rel_yaw, lateral)
    rows = []
    for t in range(steps):
        grip = 1.0 if t >= close_at else 0.0
        obs = obs_spawn if t == 0 else obs_close if t == close_at else obs_open
        if carry is not None and t == close_at + 1:
            obs = [0.0] * 9 + square_object(carry[1], 0.0, 0.0, nut_pos=carry[0])
        rows.append({"t": t, "obs": obs,
                     "action": [0.0] * 7 + [grip], "reward": 0.0, "branch": "no_buffer",
                     "values": {}, "plans": [], "target": None, "latency_ms": 1.0})
    trace = {"schema": "segbench.trace", "version": 1, "task": "robosuite_square-v0",
             "layout": {"fields": [{"name": "robot0_eef_pos", "start": 0, "len": 3},
                                   {"name": "robot0_eef_quat", "start": 3, "len": 4},
                                   {"name": "robot0_gripper_qpos", "start": 7, "len": 2},
                                   {"name": "object", "start": 9, "len": 14}]},
             "success": success, "steps": rows}
    with gzip.open(path, "wt") as f:
        json.dump(trace, f)


def test_yaw_error_is_modulo_pi_and_split_by_nut_yaw(tmp_path):
    traces = tmp_path / "traces"
    traces.mkdir()
    # Aligned up to the gripper's symmetry: a hand turned by 180 deg holds the handle as well.
    write_trace(traces / "episode_0000.json.gz", nut_yaw=20.0, rel_yaw=180.0, lateral=0.002, close_at=3, success=True)
    # 30 deg off, 2.5 cm beside the handle line, nut past the wrist's wrap.
    # Then carried 1 cm from the peg, turned 10 deg off its sides (100 = 90 + 10).
    write_trace(traces / "episode_0001.json.gz", nut_yaw=120.0, rel_yaw=-30.0, lateral=-0.025, close_at=2,
                carry=((sg.PEG_XY[0] + 0.01, sg.PEG_XY[1], 0.95), 100.0))
    # Never closes.
    write_trace(traces / "episode_0002.json.gz", nut_yaw=0.0, rel_yaw=0.0, lateral=0.0, close_at=99)
    rows, never = sg.trace_rows(str(traces))
    assert never == 1
    assert [r["t"] for r in rows] == [3, 2]
    assert rows[0]["yaw_err"] == pytest.approx(0.0, abs=1e-6)
    assert rows[1]["yaw_err"] == pytest.approx(30.0, abs=1e-6)
    assert rows[1]["lateral"] == pytest.approx(0.025)
    assert rows[1]["nut_yaw"] == pytest.approx(120.0)
    # The spawn height of step 0 is not a lift; the carry step is.
    assert rows[0]["peg"] is None
    assert rows[1]["peg"] == pytest.approx((0.01, 10.0))
    line = sg.summary("t", rows, never)
    assert "|nut yaw| <= 90 [n 1, yaw err mean 0.0" in line
    assert "> 90 [n 1, yaw err mean 30.0 median 30.0 deg, lateral mean 25.0 mm, aligned 0/1]" in line
    assert "never closed 1" in line and "successes 1" in line
    assert "lifted the nut 1, brought it within 3 cm of the peg 1 (yaw off the peg there: 10 deg)" in line
    # Closed from step 3 and step 2 of 6: one attempt of 3 and one of 4 steps, neither counts.
    assert [r["attempts"] for r in rows] == [0, 0]
    assert "grasp attempts (closed >= 5 steps) per episode mean 0.0" in line


def test_grasp_attempts_are_closed_runs_of_five_steps_or_more():
    closed, opened = [1.0] * 5, [0.0] * 3
    # Two attempts; a 4-step flicker does not count; a run at the very end does.
    assert sg.grasp_attempts(closed + opened + [1.0] * 4 + opened + closed + [1.0]) == 2
    assert sg.grasp_attempts(opened + closed) == 1
    assert sg.grasp_attempts([0.6] * 4 + [0.4] + [0.6] * 4) == 0
    assert sg.grasp_attempts([]) == 0


def test_demos_are_read_at_their_first_closing_step(tmp_path):
    path = tmp_path / "demos.hdf5"
    with h5py.File(path, "w") as f:
        for i, (nut, rel) in enumerate([(10.0, 0.0), (-150.0, 12.0)]):
            g = f.create_group(f"data/demo_{i}")
            actions = np.zeros((5, 8))
            actions[2:, 7] = 1.0
            obj = np.array([square_object(nut, 70.0, 0.04)] * 5)
            # The quaternion's sign is arbitrary (q and -q are one rotation): flip it here.
            obj[2] = square_object(nut, rel, 0.001, sign=-1.0)
            g.create_dataset("actions", data=actions)
            g.create_dataset("obs/object", data=obj)
    rows = sg.demo_rows(str(path))
    assert [r["name"] for r in rows] == ["demo_0", "demo_1"]
    assert [round(r["yaw_err"], 6) for r in rows] == [0.0, 12.0]
    assert rows[1]["nut_yaw"] == pytest.approx(-150.0)


def test_bad_input_names_the_problem(tmp_path, capsys):
    with pytest.raises(SystemExit):
        sg.main(["--traces", str(tmp_path / "missing")])
    assert "is not a folder" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    with gzip.open(bad / "episode_0000.json.gz", "wt") as f:
        json.dump({"schema": "other", "version": 1}, f)
    with pytest.raises(SystemExit, match="not a segbench.trace version 1 file"):
        sg.trace_rows(str(bad))
