"""``segbench.collect`` and ``segbench.read_dataset`` against the Gymnasium env and against a
file written by the ``segbench collect`` CLI: same seed, same observations, bit for bit."""

import os
import subprocess

import numpy as np
import pytest

import segbench


def replay(task, seed, actions):
    """Observations of a ``SegbenchEnv`` episode driven by ``actions``, flat, as the dataset
    stores them (``collect`` keeps episodes running after success)."""
    env = segbench.SegbenchEnv(task, terminate_on_success=False)
    env.reset(seed=seed)
    rows = [env.flat_obs()]
    expert_actions = []
    for a in actions:
        expert_actions.append(env.expert_action())
        env.step(a)
        rows.append(env.flat_obs())
    return np.stack(rows), np.stack(expert_actions)


def check_against_env(ds, task):
    assert ds.env_args["segbench_id"] == task
    seeds = ds.env_args["demo_seeds"]
    for demo, seed in zip(ds.demos, seeds):
        rows, expert_actions = replay(task, seed, demo.actions)
        assert rows[:-1].tobytes() == demo.flat_obs.tobytes()
        assert rows[1:].tobytes() == demo.flat_next_obs.tobytes()
        assert expert_actions.tobytes() == demo.actions.tobytes()


def test_collect_then_read_matches_the_env(tmp_path):
    out = tmp_path / "lift.hdf5"
    report = segbench.collect("lift_cube", 3, out)
    assert report["kept"] == 3 and report["seeds"] == [0, 1, 2] and report["task"] == "lift_cube-v0"
    ds = segbench.read_dataset(out)
    assert len(ds) == 3 and not ds.layout_inferred
    assert [n for n, _, _ in ds.layout][:3] == ["eef_pos", "eef_quat", "gripper"]
    assert set(ds.masks) == {"train", "valid"}
    d = ds[0]
    assert d.obs["eef_pos"].shape == (len(d), 3) and d.actions.shape == (len(d), 8)
    assert d.dones[-1] and not d.dones[:-1].any()
    assert d.rewards[-1] == 1.0
    check_against_env(ds, "lift_cube-v0")


def test_the_cli_writes_the_same_observations(tmp_path):
    """Needs the CLI: ``SEGBENCH_BIN`` (set by scripts/python_tests.sh), else
    target/release/segbench; skipped, saying so, only when neither exists."""
    here = os.path.dirname(os.path.abspath(__file__))
    binary = os.environ.get("SEGBENCH_BIN") or os.path.join(here, "..", "..", "target", "release", "segbench")
    if not os.path.exists(binary):
        if os.environ.get("SEGBENCH_BIN"):
            raise AssertionError(f"SEGBENCH_BIN={binary} does not exist")
        pytest.skip(f"no segbench CLI at {binary} (build it with cargo build --release -p segbench)")
    out = tmp_path / "cli.hdf5"
    subprocess.run([binary, "collect", "--task", "package", "--episodes", "2", "--out", str(out)], check=True,
                   capture_output=True)
    check_against_env(segbench.read_dataset(out), "package-v0")


def test_bad_collect_and_read_input(tmp_path):
    with pytest.raises(ValueError, match=r"invalid episodes: `0` \(accepted: an integer in 1 ..= 10000\)"):
        segbench.collect("lift_cube", 0, tmp_path / "x.hdf5")
    with pytest.raises(ValueError, match="unknown task `nope`"):
        segbench.collect("nope", 1, tmp_path / "x.hdf5")
    with pytest.raises(FileNotFoundError, match="missing.hdf5"):
        segbench.read_dataset(tmp_path / "missing.hdf5")
    junk = tmp_path / "junk.hdf5"
    junk.write_bytes(b"not an hdf5 file")
    with pytest.raises(ValueError, match="junk.hdf5"):
        segbench.read_dataset(junk)
