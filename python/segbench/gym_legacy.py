"""The native tasks for ``gym`` 0.26, the package robomimic 0.3.0's ``EnvGym`` imports (robomimic's
GYM environment type), so robomimic can create an environment from a ``segbench collect``
dataset's metadata (``env_args = {"type": 2, "env_name": "segbench/<task>", ...}``) and roll
policies out during ``train.py``.

gym loads this through the package's ``gym.envs`` entry point (``register_all``) whenever it is
imported, so nothing needs importing ``segbench`` first. robomimic 0.3.0 speaks gym's old API:
``reset()`` returns the observation alone, ``step`` returns ``(obs, reward, done, info)``, and
``EnvGym`` hands the policy ``{"flat": obs}``; so the observation here is the flat vector in layout
order (``collect`` stores it as ``obs/flat`` too), ``done`` is terminated or truncated, and
``_check_success()`` gives robomimic's ``{"task": success}``. Episode seeds: robomimic resets
without a seed, so episode k of an env uses seed ``first_seed + k`` (default 100000, the seeds
``segbench eval`` uses, never a demo's).
"""

import numpy as np

from . import _native
from .env import ACTION_HIGH, ACTION_LOW, _F32, as_action_bytes

EVAL_SEED_BASE = 100000


def _gym():
    import gym

    return gym


def _make_class():
    """The env class, built on first use: its base is gym's, imported lazily so ``import
    segbench`` never needs gym."""
    gym = _gym()

    class SegbenchLegacyEnv(gym.Env):
        """One native task with gym's pre-0.26 step API (what robomimic 0.3.0 calls)."""

        metadata = {"render_modes": []}

        def __init__(self, task, first_seed=EVAL_SEED_BASE):
            self._env = _native.Env(task)
            self.task_id, layout, self.max_episode_steps, _ = self._env.spec()
            dim = sum(size for _, size in layout)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
            self.action_space = gym.spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
            self._next_seed = int(first_seed)
            self._success = False

        def reset(self, seed=None, **kwargs):
            if seed is not None:
                self._next_seed = int(seed)
            self.episode_seed = self._next_seed
            self._next_seed += 1
            self._success = False
            return np.frombuffer(self._env.reset(self.episode_seed), dtype=_F32).copy()

        def step(self, action):
            data, shape = as_action_bytes(np.asarray(action, dtype=np.float32).reshape(-1))
            obs, reward, terminated, truncated, success = self._env.step(data, shape)
            self._success = self._success or bool(success)
            done = bool(terminated or truncated)
            return np.frombuffer(obs, dtype=_F32).copy(), float(reward), done, {"success": bool(success)}

        def _check_success(self):
            return {"task": self._success}

        def render(self, mode="human", **kwargs):
            raise NotImplementedError("segbench tasks do not render")

    return SegbenchLegacyEnv


_CLASS = None


def make(task, **kwargs):
    """gym's entry point: a ``SegbenchLegacyEnv`` of ``task``."""
    global _CLASS
    if _CLASS is None:
        _CLASS = _make_class()
    return _CLASS(task, **kwargs)


def register_all():
    """Registers every native task with gym under the plugin's namespace (``segbench/<task>``;
    gym sets the namespace from the entry point's name). gym calls this while ``import gym`` is
    still running, so only its registration module is complete."""
    from gym.envs.registration import register

    for task in _native.task_ids():
        register(
            id=task,
            entry_point="segbench.gym_legacy:make",
            kwargs={"task": task},
            # gym's checker and TimeLimit expect the new 5-tuple API; the Rust env enforces
            # the horizon itself.
            disable_env_checker=True,
        )
