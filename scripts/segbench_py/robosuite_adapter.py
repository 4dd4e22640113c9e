"""robosuite tasks (Lift, PickPlaceCan, NutAssemblySquare) behind segbench's environment protocol.

One :class:`RobosuiteEnv` wraps one robosuite environment with a Panda arm and an OSC_POSE
controller. It speaks the Gymnasium-style protocol the Rust bridge expects
(``reset(seed=...) -> (obs, info)``, ``step(action) -> (obs, reward, terminated, truncated,
info)`` with ``info["success"]``) plus segbench's extras (``obs_layout``, ``max_episode_steps``,
``control_hz``, ``sim_state()``, ``make_expert()``, ``env_args()``).

Choices, and why:

* Actions are segbench's absolute 8-d pose ``[x, y, z, qx, qy, qz, qw, gripper 0..1]`` of the
  frame the observation reports (``robot0_eef_pos`` is the grip site, ``robot0_eef_quat`` the
  hand body). robosuite 1.5's OSC accepts absolute goals (``input_type: absolute``, world
  frame), so the adapter only re-expresses the hand orientation as the grip site's rotation
  vector (a constant offset measured at reset) and maps the gripper to robosuite's -1..1. No
  per-step clipping: the target is the controller goal, as in Diffusion Policy's absolute-action
  robomimic runs.
* Observations are robomimic's low-dim keys, concatenated in robomimic's order:
  ``robot0_eef_pos`` (3), ``robot0_eef_quat`` (4, xyzw), ``robot0_gripper_qpos`` (2),
  ``object`` (robosuite's ``object-state``: 10 for Lift, 14 for Can and Square).
* Seeding: robosuite takes its seed at construction and ``reset()`` takes none, so each reset
  rewinds the env's own numpy generator (shared with the placement samplers) to the state of
  ``default_rng(seed)``. ``hard_reset=False`` (resets take milliseconds, not ~170 ms) and no
  initial joint noise, so one seed gives bit-identical episodes in any process.
* Horizon 400 control steps (20 Hz) for all three, robomimic's rollout horizon for the
  Lift / Can / Square PH datasets. An episode terminates on the env's own success check
  (unless ``set_terminate_on_success(False)``, which demo collection uses).
* Perturbation (Lift and Can, ``perturb=True``): once per episode, at a seeded step, the object
  is teleported on the table / in its bin to a seeded pose away from the gripper, provided it
  still rests where it was (never out of, or into, the fingers).
* ``control="delta"`` runs the controller the way robomimic's datasets were recorded: OSC_POSE
  deltas in the world frame, relative to the achieved grip-site pose, ``[-1, 1]`` scaled by
  ``output_max`` (0.05 m, 0.5 rad). The env still takes segbench's absolute action and turns it
  into that 7-d command (clipped to ``[-1, 1]`` as robosuite clips it), keeping the command in
  ``last_command``; ``robomimic_export`` uses this to write robomimic-style delta datasets.
"""

import json
import logging

import numpy as np

from . import rotations as rot

# robosuite logs warnings at import (private macro file, optional robot models) and for every
# controller part a Panda lacks; they say nothing about these tasks, so keep only errors.
class _OnlyErrors(logging.Filter):
    def filter(self, record):
        return record.levelno >= logging.ERROR


logging.getLogger("robosuite_logs").addFilter(_OnlyErrors())

import robosuite  # noqa: E402  (after the log filter on purpose)
from robosuite.controllers import load_composite_controller_config  # noqa: E402

CONTROL_HZ = 20
# Sparse reward, as robomimic's datasets use it.
REWARD_SUCCESS = 1.0


class TaskInfo:
    """Static facts of one task."""

    def __init__(self, env_name, horizon, perturbable):
        self.env_name = env_name
        self.horizon = horizon
        self.perturbable = perturbable


TASKS = {
    "lift": TaskInfo("Lift", 400, True),
    "can": TaskInfo("PickPlaceCan", 400, True),
    "square": TaskInfo("NutAssemblySquare", 400, False),
}

OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
# robomimic renames robosuite's "object-state" to "object".
_RAW_KEY = {"object": "object-state"}

# Perturbation: the step at which the object is moved is drawn from this window (inclusive),
# early enough that a demonstrator has not grasped yet; the move is this far (m), to a spot at
# least PERTURB_CLEARANCE (m, horizontally) from the grip site: the open fingers reach ~5 cm
# to either side of it and the can is ~3.5 cm in radius, so closer spots can land in a finger.
PERTURB_WINDOW = (8, 25)
PERTURB_DISTANCE = (0.08, 0.14)
PERTURB_CLEARANCE = 0.11
# Stream id that separates the perturbation generator from the scene generator of one seed.
_PERTURB_STREAM = 0x5E6B


# Controller modes: segbench's absolute goals, or robomimic's deltas (see the module docs).
CONTROLS = ("absolute", "delta")


def controller_config(control="absolute"):
    """Panda OSC_POSE composite config with world-frame goals, absolute or delta."""
    if control not in CONTROLS:
        raise ValueError(f"unknown control {control!r}; known: {', '.join(CONTROLS)}")
    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = dict(cfg["body_parts"]["right"])
    arm["input_type"] = control
    arm["input_ref_frame"] = "world"
    cfg["body_parts"] = {"right": arm}
    return cfg


def _seed_int(seed):
    if seed is None:
        raise ValueError("reset needs an explicit integer seed (segbench never seeds from the clock)")
    if isinstance(seed, (bool, float)) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class RobosuiteEnv:
    """One robosuite task with segbench's action and observation conventions.

    Args:
        task: ``"lift"``, ``"can"`` or ``"square"``.
        perturb: move the object once mid-episode (Lift and Can only).
        horizon: episode length in control steps; default robomimic's 400.
        control: ``"absolute"`` (default) or ``"delta"`` (robomimic's controller inputs).
    """

    def __init__(self, task, perturb=False, horizon=None, control="absolute"):
        if task not in TASKS:
            raise ValueError(f"unknown robosuite task {task!r}; known: {', '.join(sorted(TASKS))}")
        info = TASKS[task]
        if perturb and not info.perturbable:
            raise ValueError(
                f"perturbation is defined for {[k for k, v in TASKS.items() if v.perturbable]}, not {task!r}"
            )
        horizon = info.horizon if horizon is None else int(horizon)
        if horizon <= 0:
            raise ValueError(f"horizon must be positive, got {horizon}")
        if control not in CONTROLS:
            raise ValueError(f"unknown control {control!r}; known: {', '.join(CONTROLS)}")
        self.task = task
        self.perturb = bool(perturb)
        self.control = control
        # The 7-d command of the latest step, as the controller received it.
        self.last_command = None
        self.max_episode_steps = horizon
        self.control_hz = float(CONTROL_HZ)
        # Demo collection turns this off so demonstrations run to the expert's last keypose.
        self.terminate_on_success = True
        self._env_kwargs = dict(
            robots="Panda",
            controller_configs=controller_config(control),
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=False,
            control_freq=CONTROL_HZ,
            # The adapter owns the horizon; robosuite must not end episodes on its own.
            horizon=horizon,
            ignore_done=True,
            hard_reset=False,
            initialization_noise=None,
            seed=0,
        )
        self.env = robosuite.make(info.env_name, **self._env_kwargs)
        self._steps = None  # None until the first reset
        self._ended = False
        self._hand_to_site = np.eye(3)
        self._obs = None
        self._perturb_step = None
        self._perturbed = False
        self._rng = None
        self._rest_z = 0.0
        self._last_raw = None
        self.seed = None
        # One reset fixes the observation sizes (object-state differs by task).
        self.reset(seed=0)
        self._steps = None
        self.obs_layout = [(k, int(np.asarray(self._last_raw[_RAW_KEY.get(k, k)]).size)) for k in OBS_KEYS]

    # ------------------------------------------------------------------ protocol

    def reset(self, seed=None, options=None):
        """Starts the episode of ``seed``; returns ``(obs, info)``."""
        seed = _seed_int(seed)
        self.seed = seed
        # Rewind robosuite's own generator in place: the placement samplers hold this object.
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        raw = self.env.reset()
        self._last_raw = raw
        sid = self.env.robots[0].eef_site_id["right"]
        site = self.env.sim.data.site_xmat[sid].reshape(3, 3)
        hand = rot.to_matrix(raw["robot0_eef_quat"])
        # Grip site and hand body are rigidly attached: one constant offset for the episode.
        self._hand_to_site = hand.T @ site
        self._steps = 0
        self._ended = False
        self._perturbed = False
        self._rng = np.random.default_rng([seed, _PERTURB_STREAM])
        self._perturb_step = int(self._rng.integers(PERTURB_WINDOW[0], PERTURB_WINDOW[1] + 1)) if self.perturb else None
        self._rest_z = float(self.object_pose()[0][2])
        self._obs = self._flatten(raw)
        return self._obs.copy(), {"success": False}

    def reset_to_state(self, state, seed=0):
        """Starts an episode at a recorded MuJoCo state ``[time, qpos, qvel]`` (robomimic's
        ``states`` row, what :meth:`sim_state` returns); returns ``(obs, info)``.

        The episode is first reset with ``seed`` (so the perturbation schedule and the
        placement generator are defined), then the state is written and the kinematics
        recomputed, as robomimic's ``reset_to`` does for its dataset playback.
        """
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        self.reset(seed=seed)
        want = self.env.sim.get_state().flatten().size
        if state.size != want:
            raise ValueError(
                f"state has {state.size} values, robosuite {TASKS[self.task].env_name} has {want} "
                "(time, qpos, qvel): a dataset of another task or robosuite version"
            )
        if not np.all(np.isfinite(state)):
            raise ValueError("state has non-finite values")
        self.env.sim.set_state_from_flattened(state)
        self.env.sim.forward()
        raw = self.env._get_observations(force_update=True)
        self._last_raw = raw
        self._rest_z = float(self.object_pose()[0][2])
        self._obs = self._flatten(raw)
        return self._obs.copy(), {"success": False}

    def step(self, action):
        """Applies one absolute pose action; returns ``(obs, reward, terminated, truncated, info)``."""
        if self._steps is None:
            raise RuntimeError("step called before reset")
        if self._ended:
            raise RuntimeError("step called after the episode ended; call reset first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (8,):
            raise ValueError(f"action must have 8 values [x,y,z,qx,qy,qz,qw,gripper], got {a.size}")
        if not np.all(np.isfinite(a)):
            bad = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"non-finite action component {bad}: {a[bad]}")
        if self._perturb_step is not None and self._steps == self._perturb_step:
            self._perturbed = self._move_object()
        self.last_command = self._to_controller(a)
        raw, _, _, _ = self.env.step(self.last_command)
        self._last_raw = raw
        self._steps += 1
        success = bool(self.env._check_success())
        terminated = success and self.terminate_on_success
        truncated = (not terminated) and self._steps >= self.max_episode_steps
        self._ended = terminated or truncated
        self._obs = self._flatten(raw)
        info = {"success": success, "perturbed": self._perturbed}
        return self._obs.copy(), REWARD_SUCCESS if success else 0.0, terminated, truncated, info

    def set_terminate_on_success(self, terminate):
        """Whether success ends the episode (default True); returns True (honoured)."""
        self.terminate_on_success = bool(terminate)
        return True

    def sim_state(self):
        """MuJoCo state ``[time, qpos, qvel]``, the layout of robomimic's ``states``."""
        return self.env.sim.get_state().flatten()

    def make_expert(self):
        """Scripted demonstrator for the current episode (after ``reset``)."""
        from .experts import make_expert

        if self._steps is None:
            raise RuntimeError("make_expert called before reset")
        return make_expert(self)

    def env_args(self):
        """robomimic-style env metadata (``env_name``, ``type`` 1 = robosuite, ``env_kwargs``)."""
        kwargs = {k: v for k, v in self._env_kwargs.items() if k != "seed"}
        return {
            "env_name": TASKS[self.task].env_name,
            "type": 1,
            "env_version": robosuite.__version__,
            "env_kwargs": kwargs,
            "segbench": {
                "task": self.task,
                "perturb": self.perturb,
                "action": "absolute eef pose [x,y,z,qx,qy,qz,qw,gripper 0..1]",
                "control": self.control,
                "obs_keys": list(OBS_KEYS),
            },
        }

    # ------------------------------------------------------------------ privileged state

    @property
    def steps(self):
        """Control steps taken in this episode."""
        return self._steps

    def obs(self):
        """The latest flat observation."""
        return self._obs.copy()

    def eef_pose(self):
        """Grip site position and hand quaternion (xyzw): the pose an action commands."""
        raw = self._last_raw
        return np.array(raw["robot0_eef_pos"]), np.array(raw["robot0_eef_quat"])

    def gripper_qpos(self):
        """Finger joint positions (m)."""
        return np.array(self._last_raw["robot0_gripper_qpos"])

    def object_model(self):
        """The robosuite object the task manipulates."""
        env = self.env
        if self.task == "lift":
            return env.cube
        if self.task == "can":
            return env.objects[env.object_id]
        return env.nuts[env.nut_id]

    def object_pose(self):
        """Position and xyzw quaternion of the manipulated object's body (live simulator state)."""
        env = self.env
        obj = self.object_model()
        bid = env.sim.model.body_name2id(obj.root_body)
        pos = np.array(env.sim.data.body_xpos[bid])
        q_wxyz = np.array(env.sim.data.body_xquat[bid])
        return pos, np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])

    def site_pos(self, name):
        """World position of a MuJoCo site."""
        sim = self.env.sim
        return np.array(sim.data.site_xpos[sim.model.site_name2id(name)])

    def body_pos(self, name):
        """World position of a MuJoCo body."""
        sim = self.env.sim
        return np.array(sim.data.body_xpos[sim.model.body_name2id(name)])

    def is_grasping(self):
        """Both finger pads touch the object (robosuite's own grasp test)."""
        return bool(self.env._check_grasp(gripper=self.env.robots[0].gripper, object_geoms=self.object_model()))

    def table_height(self):
        """Height of the surface the object starts on (m)."""
        if self.task == "can":
            return float(self.env.bin1_pos[2])
        return float(self.env.model.mujoco_arena.table_offset[2])

    def can_target(self):
        """Centre of the Can's quadrant of bin 2 (where the success check wants it)."""
        env = self.env
        lo = np.array(env.bin2_pos[:2], dtype=np.float64)
        half = np.array(env.bin_size[:2]) / 2.0
        oid = env.object_id
        if oid in (0, 2):
            lo[0] -= half[0]
        if oid < 2:
            lo[1] -= half[1]
        return np.array([lo[0] + half[0] / 2.0, lo[1] + half[1] / 2.0, float(env.bin2_pos[2])])

    def peg_pos(self):
        """Position of the square nut's peg."""
        return self.body_pos("peg1")

    # ------------------------------------------------------------------ internals

    def _flatten(self, raw):
        return np.concatenate([np.asarray(raw[_RAW_KEY.get(k, k)], dtype=np.float64).reshape(-1) for k in OBS_KEYS])

    def hand_to_site(self):
        """Rotation (3x3) from the hand body's frame to the grip site's, constant per robot."""
        return self._hand_to_site.copy()

    def site_pose(self):
        """Grip-site position and rotation matrix: the frame the controller moves."""
        sid = self.env.robots[0].eef_site_id["right"]
        sim = self.env.sim
        return np.array(sim.data.site_xpos[sid]), np.array(sim.data.site_xmat[sid]).reshape(3, 3)

    def _to_controller(self, a):
        """Absolute hand pose + gripper 0..1 -> the controller's 7-d input.

        Absolute: ``[pos, site rotvec, gripper -1..1]``. Delta: the change from the grip
        site's current pose to the target, world frame, divided by ``output_max`` and clipped
        to ``[-1, 1]`` (rotation as the world-frame rotation vector taking the site's current
        orientation to the target's, ``R_target = R(delta) @ R_site``).
        """
        site = rot.to_matrix(a[3:7]) @ self._hand_to_site
        grip = 2.0 * float(np.clip(a[7], 0.0, 1.0)) - 1.0
        if self.control == "absolute":
            rotvec = rot.Rotation.from_matrix(site).as_rotvec()
            return np.concatenate([a[0:3], rotvec, [grip]])
        arm = self.env.robots[0].part_controllers["right"]
        out_max = np.asarray(arm.output_max, dtype=np.float64)
        # After a step, MuJoCo's site poses are those of the last substep's start (step2
        # integrates after computing them); the controller re-runs the kinematics before it
        # reads the pose a delta applies to, so do the same (forward changes no state).
        self.env.sim.forward()
        pos, cur = self.site_pose()
        d_rot = rot.Rotation.from_matrix(site @ cur.T).as_rotvec()
        delta = np.concatenate([a[0:3] - pos, d_rot]) / out_max
        return np.concatenate([np.clip(delta, -1.0, 1.0), [grip]])

    def _perturb_region(self):
        """Axis-aligned xy box the object may be moved into."""
        if self.task == "lift":
            return (-0.12, 0.12), (-0.12, 0.12)
        env = self.env
        # Inside bin 1, away from its walls (its walls are 1 cm thick; the can is ~7 cm wide).
        hx = env.bin_size[0] / 2.0 - 0.06
        hy = env.bin_size[1] / 2.0 - 0.06
        return (env.bin1_pos[0] - hx, env.bin1_pos[0] + hx), (env.bin1_pos[1] - hy, env.bin1_pos[1] + hy)

    def _move_object(self):
        """Teleports the resting object to a seeded spot; returns whether it moved."""
        pos, quat = self.object_pose()
        eef, _ = self.eef_pose()
        # Draw every number first so the stream does not depend on which check fails.
        draws = [
            (self._rng.uniform(*PERTURB_DISTANCE), self._rng.uniform(-np.pi, np.pi), self._rng.uniform(-np.pi, np.pi))
            for _ in range(64)
        ]
        # Only a resting object moves: never out of the fingers.
        if self.is_grasping() or pos[2] > self._rest_z + 0.01:
            return False
        (xlo, xhi), (ylo, yhi) = self._perturb_region()
        for dist, heading, yaw in draws:
            new = pos[:2] + dist * np.array([np.cos(heading), np.sin(heading)])
            if not (xlo <= new[0] <= xhi and ylo <= new[1] <= yhi):
                continue
            if np.linalg.norm(new - eef[:2]) < PERTURB_CLEARANCE:
                continue
            q_new = rot.Rotation.from_rotvec([0.0, 0.0, yaw]) * rot.Rotation.from_quat(quat)
            q_xyzw = q_new.as_quat()
            joint = self.object_model().joints[0]
            sim = self.env.sim
            sim.data.set_joint_qpos(joint, np.concatenate([[new[0], new[1], pos[2]], rot.xyzw_to_wxyz(q_xyzw)]))
            sim.data.set_joint_qvel(joint, np.zeros(6))
            sim.forward()
            return True
        return False
