"""Datasets ``segbench collect`` writes carry robomimic's environment metadata:

* native tasks: robomimic's GYM type with ``env_name = "segbench/<task>"``; with the package
  installed, robomimic 0.3.0's own ``train.py`` trains BC on a collected file WITH rollouts in
  that env (created by robomimic's ``EnvUtils`` through gym 0.26 and the package's ``gym.envs``
  entry point) and reports the rollout success rate;
* robosuite tasks: robomimic's ROBOSUITE type with robosuite's ``env_name`` and ``env_kwargs``;
  checked by creating and stepping the env with ``robosuite.make(env_name, **env_kwargs)``.

robomimic (and torch) are optional: these tests run when robomimic imports, and fail instead
of skipping when ``SEGBENCH_REQUIRE_ROBOMIMIC=1`` (scripts/python_tests.sh sets it when
``scripts/setup_robomimic.sh`` has installed robomimic).
"""

import json
import os
import re
import subprocess
import sys

import h5py
import numpy as np
import pytest

import segbench

REQUIRED = os.environ.get("SEGBENCH_REQUIRE_ROBOMIMIC") == "1"


def need(module):
    try:
        return __import__(module)
    except ImportError as e:
        if REQUIRED:
            raise AssertionError(f"SEGBENCH_REQUIRE_ROBOMIMIC=1 but {module} does not import: {e}") from e
        pytest.skip(f"{module} not installed (bash scripts/setup_robomimic.sh)")


def bc_config(data, out, horizon, epochs, steps, episodes):
    """robomimic's default BC config, made small: `epochs` x `steps` gradient steps on the
    `flat` observation (what robomimic's EnvGym hands the policy), rollouts every epoch."""
    from robomimic.config import config_factory

    c = config_factory("bc")
    with c.values_unlocked():
        c.train.data = str(data)
        c.train.output_dir = str(out)
        c.train.num_epochs = epochs
        c.train.batch_size = 64
        c.train.hdf5_filter_key = "train"
        c.train.cuda = False
        c.train.seed = 0
        c.experiment.name = "segbench_bc"
        c.experiment.epoch_every_n_steps = steps
        c.experiment.validate = False
        c.experiment.logging.log_tb = False
        c.experiment.render_video = False
        c.experiment.save.enabled = False
        c.experiment.rollout.enabled = True
        c.experiment.rollout.n = episodes
        c.experiment.rollout.horizon = horizon
        c.experiment.rollout.rate = 1
        c.experiment.rollout.warmstart = 0
        c.experiment.rollout.terminate_on_success = True
        c.observation.modalities.obs.low_dim = ["flat"]
        c.observation.modalities.obs.rgb = []
    return c


def test_native_metadata_is_robomimic_gym_and_keeps_segbench_reading(tmp_path):
    out = tmp_path / "lift.hdf5"
    segbench.collect("lift_cube", 2, out)
    with h5py.File(out, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        flat = f["data/demo_0/obs/flat"][()]
        fields = [f["data/demo_0/obs"][k][()] for k in ("eef_pos", "eef_quat", "gripper")]
    assert args["type"] == 2 and args["env_name"] == "segbench/lift_cube-v0"
    assert args["segbench_id"] == "lift_cube-v0" and args["env_kwargs"] == {}
    assert args["demo_seeds"] == [0, 1]
    assert flat[:, :8].tobytes() == np.concatenate(fields, axis=1).tobytes()
    # segbench's own reader reads the layout's fields, not `flat`.
    ds = segbench.read_dataset(out)
    assert "flat" not in ds[0].obs and ds[0].flat_obs.tobytes() == flat.tobytes()


def test_robomimic_creates_the_env_from_the_metadata(tmp_path):
    need("robomimic")
    need("gym")
    import robomimic.utils.env_utils as EnvUtils
    import robomimic.utils.file_utils as FileUtils

    out = tmp_path / "reach.hdf5"
    segbench.collect("reach_target", 2, out)
    meta = FileUtils.get_env_metadata_from_dataset(str(out))
    env = EnvUtils.create_env_from_metadata(env_meta=meta, render=False, render_offscreen=False)
    assert env.name == "segbench/reach_target-v0"
    obs = env.reset()
    assert set(obs) == {"flat"}
    ds = segbench.read_dataset(out)
    # robomimic's reset draws the eval seeds (100000 + k); replaying a demo needs its seed.
    env.env.unwrapped.reset(seed=ds.env_args["demo_seeds"][0])
    for a in ds[0].actions:
        obs, reward, done, info = env.step(a)
        if done:
            break
    # The demo's actions solve the task in the env robomimic made (it ends at success).
    assert done and env.is_success()["task"] and reward == 1.0


def test_robomimic_train_py_trains_bc_with_rollouts_on_a_native_dataset(tmp_path, report):
    need("torch")
    need("robomimic")
    need("gym")
    task = "lift_cube-v0"
    data = tmp_path / "lift.hdf5"
    segbench.collect(task, 20, data)
    horizon = segbench.SegbenchEnv(task).max_episode_steps
    cfg = bc_config(data, tmp_path / "runs", horizon, epochs=3, steps=50, episodes=5)
    cfg_path = tmp_path / "bc.json"
    cfg_path.write_text(cfg.dump())
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    run = subprocess.run(
        [sys.executable, "-m", "robomimic.scripts.train", "--config", str(cfg_path)],
        capture_output=True, text=True, env=env, timeout=900,
    )
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-4000:]
    assert "finished run successfully!" in log, log[-4000:]
    # One rollout block per epoch, each with robomimic's success rate.
    rates = [float(x) for x in re.findall(r'"Success_Rate": ([0-9.]+)', log)]
    assert len(rates) == 3, log[-4000:]
    assert f"rollout: env=segbench/{task}, horizon={horizon}" in log
    report(f"robomimic 0.3.0 train.py BC on {task} (20 demos, 3 x 50 steps): rollout success per epoch {rates}")


def test_robosuite_metadata_recreates_the_env_in_robosuite():
    robosuite = need("robosuite")
    scripts = os.path.join(os.path.dirname(__file__), "..", "..", "scripts")
    sys.path.insert(0, os.path.abspath(scripts))
    try:
        from segbench_py.robosuite_adapter import RobosuiteEnv
    finally:
        sys.path.pop(0)
    args = RobosuiteEnv(task="lift").env_args()
    assert args["type"] == 1 and args["env_name"] == "Lift"
    env = robosuite.make(args["env_name"], **args["env_kwargs"])
    env.reset()
    low, high = env.action_spec
    obs, reward, done, info = env.step(np.zeros_like(low))
    assert "robot0_eef_pos" in obs and "object-state" in obs
    # robosuite takes its own 7-d OSC_POSE command; segbench's files store the 8-d absolute
    # pose, so a robomimic policy trained on them cannot drive this env (README).
    assert env.action_dim == 7
    env.close()
