"""``SegbenchEnv``: one native task as a ``gymnasium.Env``.

Observations are a ``Dict`` of float32 ``Box`` fields named by the task's layout (``eef_pos``,
``eef_quat``, ``gripper``, then task state); actions are the 8-d absolute pose ``[x, y, z, qx,
qy, qz, qw, gripper]`` (gripper 0 open .. 1 closed). The Rust env validates every action, so a
wrong shape, a NaN or a step before reset raises ``ValueError`` with the Rust message.

Seeds: ``reset(seed=s)`` resets the Rust env with seed ``s`` (the seed ``segbench collect``
gives demo ``s``); ``reset()`` without a seed draws the episode seed from ``self.np_random``, so
a seeded first reset makes every later episode reproducible too.
"""

import numpy as np
import gymnasium as gym
from gymnasium import spaces

from . import _native

# The action box: the gripper's workspace (positions beyond it are clamped by the Rust side),
# unit-range quaternion components (normalised by the Rust side) and the gripper command.
ACTION_LOW = np.array([-0.5, -0.5, 0.01, -1.0, -1.0, -1.0, -1.0, 0.0], dtype=np.float32)
ACTION_HIGH = np.array([0.5, 0.5, 0.6, 1.0, 1.0, 1.0, 1.0, 1.0], dtype=np.float32)

_F32 = np.dtype("<f4")


def observation_space(layout):
    """The ``Dict`` space of a layout ``[(name, size), ...]``: unbounded float32 boxes (task
    state such as object positions has no declared range)."""
    return spaces.Dict(
        {name: spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32) for name, size in layout}
    )


def action_space():
    """The 8-d absolute end-effector pose ``Box``."""
    return spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)


def split_fields(flat, layout):
    """Fresh per-field arrays of a flat observation (the last axis is the layout's)."""
    out = {}
    start = 0
    for name, size in layout:
        out[name] = np.array(flat[..., start : start + size], dtype=np.float32)
        start += size
    return out


def as_action_bytes(action):
    """float32 bytes and shape of an action (shape and values are checked by the Rust side)."""
    a = np.ascontiguousarray(action, dtype=_F32)
    return a.tobytes(), list(a.shape)


class Expert:
    """A task's scripted expert for one episode: ``act(obs)`` maps an observation (a layout
    dict, or the flat vector) to the next 8-d action. Get one from ``env.unwrapped.expert()``
    right after ``reset``: it plans its keyposes from the reset state, as in ``segbench
    collect``."""

    def __init__(self, native, layout):
        self._native = native
        self._layout = list(layout)

    def act(self, obs):
        if isinstance(obs, dict):
            flat = np.concatenate([np.asarray(obs[n], dtype=_F32).reshape(-1) for n, _ in self._layout])
        else:
            flat = np.ascontiguousarray(obs, dtype=_F32).reshape(-1)
        return np.array(self._native.act(flat.tobytes()), dtype=np.float32)

    def planned_keyposes(self):
        """The keyposes planned so far, ``(K, 8)``."""
        return np.array(self._native.planned_keyposes(), dtype=np.float32).reshape(-1, 8)

    def is_done(self):
        """True once the whole plan (with its final dwell) has been executed."""
        return self._native.is_done()


class SegbenchEnv(gym.Env):
    """One native segbench task (``task``: a registered id or bare name, e.g. ``lift_cube``).

    ``terminate_on_success=False`` keeps an episode running after success until the horizon
    (what ``segbench collect`` does while the expert finishes its plan).
    """

    metadata = {"render_modes": []}

    def __init__(self, task, terminate_on_success=True, render_mode=None):
        if render_mode is not None:
            raise ValueError(f"invalid render_mode: {render_mode!r} (accepted: None; segbench tasks do not render)")
        self._env = _native.Env(task)
        self.task_id, layout, self.max_episode_steps, self.control_hz = self._env.spec()
        self.obs_layout = [(name, int(size)) for name, size in layout]
        self._env.set_terminate_on_success(bool(terminate_on_success))
        self.observation_space = observation_space(self.obs_layout)
        self.action_space = action_space()
        self.render_mode = None
        self._flat = None
        self._expert = None
        self.episode_seed = None

    # -- Gymnasium API ----------------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        self._flat = np.frombuffer(self._env.reset(episode_seed), dtype=_F32)
        self.episode_seed = episode_seed
        # Planned now, from the reset state, exactly as `segbench collect` plans it.
        self._expert = Expert(self._env.expert(), self.obs_layout)
        return split_fields(self._flat, self.obs_layout), {"seed": episode_seed}

    def step(self, action):
        data, shape = as_action_bytes(action)
        obs, reward, terminated, truncated, success = self._env.step(data, shape)
        self._flat = np.frombuffer(obs, dtype=_F32)
        info = {"success": bool(success)}
        return split_fields(self._flat, self.obs_layout), float(reward), bool(terminated), bool(truncated), info

    # -- segbench extras --------------------------------------------------------------------

    def expert(self):
        """The scripted expert of the current episode (``ValueError`` before ``reset``)."""
        if self._expert is None:
            # Let the Rust side say what is wrong (no episode yet).
            self._env.expert()
        return self._expert

    def expert_action(self):
        """The expert's next action for the latest observation."""
        return self.expert().act(self._flat)

    def flat_obs(self):
        """The latest observation as one float32 vector in layout order."""
        if self._flat is None:
            raise ValueError("no observation yet: call reset(seed) first")
        return self._flat.copy()

    def sim_state(self):
        """The simulator state as ``segbench collect`` stores it (float32)."""
        return np.frombuffer(self._env.sim_state(), dtype=_F32).copy()
