"""Writes robomimic-style low-dim datasets (7-d OSC_POSE delta actions) from the scripted experts.

Real robomimic datasets cannot be downloaded here, yet ``segbench train --dataset`` must read
them. This module produces files of the same kind by the same route robomimic's were made:
a demonstrator drives robosuite's OSC_POSE controller with *delta* commands (world frame,
relative to the achieved grip-site pose, scaled by ``output_max``), the raw episode keeps the
commands and the MuJoCo states, and the observations are regenerated from the states
(robomimic's ``dataset_states_to_obs``: set the state, ``forward``, read the observables).
The demonstrator is our scripted expert; its absolute targets become delta commands inside
:class:`~segbench_py.robosuite_adapter.RobosuiteEnv` with ``control="delta"``.

Alongside the HDF5 file, ``--reference`` writes JSON a test can check a converter against:
per demo the env seed, the expert's absolute 8-d actions, the goal the controller actually
set at each step (grip-site position, and the hand orientation that goal implies), and which
steps the ``[-1, 1]`` clip changed.

``--control absolute`` writes robosuite's absolute inputs instead (``[pos, site rotvec,
gripper]``, ``control_delta: false``), the layout of Diffusion Policy's ``*_abs`` datasets.

Run as its own process (``python -m segbench_py.robomimic_export ...``): h5py bundles its own
libhdf5, which must not meet the one the Rust side links inside one process.
"""

import argparse
import json
import os
import sys

import numpy as np

from . import rotations as rot
from .robosuite_adapter import TASKS, RobosuiteEnv, robosuite

# robomimic's low-dim observation keys for a single Panda (robosuite's names; "object" is
# robosuite's "object-state").
OBS_KEYS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "robot0_joint_pos_cos",
    "robot0_joint_pos_sin",
    "robot0_joint_vel",
)
_RAW_KEY = {"object": "object-state"}


def robomimic_env_args(env, control):
    """``data.attrs["env_args"]`` as robomimic writes it for robosuite (env type 1), with the
    controller described in robosuite 1.2's OSC_POSE form (``control_delta``), the form the
    published datasets carry."""
    arm = env.env.robots[0].part_controllers["right"]
    out_max = [float(v) for v in np.asarray(arm.output_max).reshape(-1)]
    out_min = [float(v) for v in np.asarray(arm.output_min).reshape(-1)]
    kwargs = {k: v for k, v in env._env_kwargs.items() if k not in ("seed", "controller_configs")}
    kwargs["robots"] = ["Panda"]
    kwargs["controller_configs"] = {
        "type": "OSC_POSE",
        "input_max": 1,
        "input_min": -1,
        "output_max": out_max,
        "output_min": out_min,
        "kp": 150,
        "damping": 1,
        "impedance_mode": "fixed",
        "kp_limits": [0, 300],
        "damping_limits": [0, 10],
        "position_limits": None,
        "orientation_limits": None,
        "uncouple_pos_ori": True,
        "control_delta": control == "delta",
        "interpolation": None,
        "ramp_ratio": 0.2,
    }
    return {
        "env_name": TASKS[env.task].env_name,
        "type": 1,
        "env_version": robosuite.__version__,
        "env_kwargs": kwargs,
    }


def _obs_from_state(env, state):
    """Observations of MuJoCo state ``state``, as robomimic's dataset_states_to_obs makes them."""
    sim = env.env.sim
    sim.set_state_from_flattened(state)
    sim.forward()
    raw = env.env._get_observations(force_update=True)
    return {k: np.asarray(raw[_RAW_KEY.get(k, k)], dtype=np.float64).reshape(-1) for k in OBS_KEYS}


def record_demo(env, seed):
    """One expert episode with recorded controller inputs; None when the expert fails.

    Runs to the end of the expert's plan (success does not cut it short), as ``segbench
    collect`` does.
    """
    env.set_terminate_on_success(False)
    obs, _ = env.reset(seed=seed)
    expert = env.make_expert()
    arm = env.env.robots[0].part_controllers["right"]
    hand_to_site = env.hand_to_site()
    steps = []
    success = False
    while True:
        state = np.array(env.env.sim.get_state().flatten())
        a = np.asarray(expert.act(obs), dtype=np.float64)
        obs, _, _, truncated, info = env.step(a)
        cmd = np.array(env.last_command)
        # The goal robosuite derived from the command (world frame: input_ref_frame "world").
        goal_pos = np.array(arm.goal_pos, dtype=np.float64)
        goal_hand = rot.from_matrix(np.array(arm.goal_ori) @ hand_to_site.T)
        clipped = bool(np.any(np.abs(cmd[:6]) >= 1.0)) if env.control == "delta" else False
        steps.append((state, a, cmd, goal_pos, goal_hand, clipped, float(info["success"])))
        success = bool(info["success"])
        if (success and expert.is_done()) or truncated:
            break
    if not success:
        return None
    final_state = np.array(env.env.sim.get_state().flatten())
    states = np.stack([s[0] for s in steps])
    obs_rows = [_obs_from_state(env, s) for s in states] + [_obs_from_state(env, final_state)]
    return {
        "seed": int(seed),
        "states": states,
        "obs": {k: np.stack([o[k] for o in obs_rows[:-1]]) for k in OBS_KEYS},
        "next_obs": {k: np.stack([o[k] for o in obs_rows[1:]]) for k in OBS_KEYS},
        "actions": np.stack([s[2] for s in steps]),
        "rewards": np.array([s[6] for s in steps]),
        "expert_actions": np.stack([s[1] for s in steps]),
        "goal_pos": np.stack([s[3] for s in steps]),
        "goal_hand_quat": np.stack([s[4] for s in steps]),
        "clipped": [s[5] for s in steps],
        "model_file": env.env.sim.model.get_xml(),
    }


def write_hdf5(path, env_args, demos):
    """The robomimic layout: ``data/demo_i/{obs,next_obs}/<key>``, ``actions``, ``rewards``,
    ``dones``, ``states``, attrs ``num_samples`` and ``model_file``; ``data`` attrs ``total``
    and ``env_args``; ``mask/train`` and ``mask/valid``."""
    import h5py

    names = [f"demo_{i}" for i in range(len(demos))]
    tmp = str(path) + ".tmp"
    with h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        total = 0
        for name, d in zip(names, demos):
            g = data.create_group(name)
            t = len(d["actions"])
            for group in ("obs", "next_obs"):
                og = g.create_group(group)
                for k, v in d[group].items():
                    og.create_dataset(k, data=v)
            g.create_dataset("actions", data=d["actions"])
            g.create_dataset("rewards", data=d["rewards"])
            dones = np.zeros(t, dtype=np.int64)
            dones[-1] = 1
            g.create_dataset("dones", data=dones)
            g.create_dataset("states", data=d["states"])
            g.attrs["num_samples"] = t
            g.attrs["model_file"] = d["model_file"]
            total += t
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(env_args)
        mask = f.create_group("mask")
        n_valid = max(1, len(names) // 10) if len(names) > 1 else 0
        mask.create_dataset("train", data=np.array(names[: len(names) - n_valid], dtype="S"))
        mask.create_dataset("valid", data=np.array(names[len(names) - n_valid :], dtype="S"))
    os.replace(tmp, path)


def main(argv=None):
    p = argparse.ArgumentParser(prog="segbench_py.robomimic_export", description=__doc__.splitlines()[0])
    p.add_argument("--task", choices=sorted(TASKS), required=True)
    p.add_argument("--demos", type=int, default=2, help="successful demos to write (default 2)")
    p.add_argument("--first-seed", type=int, default=0, help="env seed of the first attempt")
    p.add_argument("--control", choices=("delta", "absolute"), default="delta")
    p.add_argument("--out", required=True, help="output HDF5 path")
    p.add_argument("--reference", help="also write the per-step reference JSON here")
    args = p.parse_args(argv)
    if args.demos < 1:
        p.error("--demos must be at least 1")
    env = RobosuiteEnv(args.task, control=args.control)
    demos = []
    seed = args.first_seed
    while len(demos) < args.demos:
        if seed - args.first_seed >= 2 * args.demos + 10:
            print(f"only {len(demos)} successes in {seed - args.first_seed} attempts", file=sys.stderr)
            return 1
        d = record_demo(env, seed)
        if d is not None:
            demos.append(d)
        seed += 1
    write_hdf5(args.out, robomimic_env_args(env, args.control), demos)
    if args.reference:
        ref = {
            "task": args.task,
            "control": args.control,
            "hand_to_site": env.hand_to_site().tolist(),
            "base_quat_wxyz": np.array(
                env.env.sim.data.body_xquat[env.env.sim.model.body_name2id(env.env.robots[0].robot_model.root_body)]
            ).tolist(),
            "demos": [
                {
                    "seed": d["seed"],
                    "expert_actions": d["expert_actions"].tolist(),
                    "goal_pos": d["goal_pos"].tolist(),
                    "goal_hand_quat": d["goal_hand_quat"].tolist(),
                    "clipped": d["clipped"],
                }
                for d in demos
            ],
        }
        with open(args.reference, "w") as f:
            json.dump(ref, f)
    clipped = sum(sum(d["clipped"]) for d in demos)
    steps = sum(len(d["actions"]) for d in demos)
    print(f"wrote {len(demos)} {args.task} demos ({steps} steps, {clipped} clipped commands) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
