"""``SegbenchVectorEnv``: N environments of one native task stepped in Rust in one call, as a
``gymnasium.vector.VectorEnv`` (``gymnasium.make_vec(..., vectorization_mode=
"vector_entry_point")`` builds it).

Autoreset is Gymnasium's default ``NEXT_STEP`` mode: the step after a sub-environment
terminates or truncates resets it (its action is ignored, reward 0, both flags false) and
``infos["autoreset"]`` marks it. Seeds: ``reset(seed=s)`` gives sub-env i seed ``s + i``
(Gymnasium's convention), a list gives each its own; sub-env i's k-th episode after that has
seed ``s_i + k N``, so no two episodes of a batch share a seed and every episode is the one
``SegbenchEnv.reset(seed=...)`` or ``segbench collect`` gives for that seed.
"""

import numpy as np
import gymnasium as gym
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import _native
from .env import _F32, action_space, as_action_bytes, observation_space, split_fields


class SegbenchVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of ``task``, stepped in lockstep in Rust."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, task, num_envs, max_episode_steps=None, render_mode=None):
        if render_mode is not None:
            raise ValueError(f"invalid render_mode: {render_mode!r} (accepted: None; segbench tasks do not render)")
        self._vec = _native.VecEnv(task, int(num_envs))
        self.task_id, layout, horizon, self.control_hz = self._vec.spec()
        if max_episode_steps is not None and int(max_episode_steps) != horizon:
            raise ValueError(
                f"invalid max_episode_steps: {max_episode_steps} (accepted: {horizon}, the horizon of {self.task_id}, "
                "which the Rust env enforces)"
            )
        self.max_episode_steps = horizon
        self.obs_layout = [(name, int(size)) for name, size in layout]
        self.num_envs = int(num_envs)
        self.single_observation_space = observation_space(self.obs_layout)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._dim = sum(size for _, size in self.obs_layout)

    def _obs(self, data):
        flat = np.frombuffer(data, dtype=_F32).reshape(self.num_envs, self._dim)
        return split_fields(flat, self.obs_layout)

    def reset(self, *, seed=None, options=None):
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = [int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
            super().reset(seed=seeds[0])
        else:
            super().reset(seed=seed)
            if seed is None:
                seeds = [int(s) for s in self.np_random.integers(0, 2**63 - 1, size=self.num_envs)]
            else:
                seeds = [int(seed) + i for i in range(self.num_envs)]
        obs = self._obs(self._vec.reset(seeds))
        return obs, {"seed": np.array(seeds, dtype=np.uint64), "_seed": np.ones(self.num_envs, dtype=bool)}

    def step(self, actions):
        data, shape = as_action_bytes(actions)
        obs, rew, term, trunc, succ, auto = self._vec.step(data, shape)
        success = np.frombuffer(succ, dtype=np.uint8).astype(bool)
        autoreset = np.frombuffer(auto, dtype=np.uint8).astype(bool)
        running = ~autoreset
        infos = {"success": success, "_success": running, "autoreset": autoreset, "_autoreset": autoreset.copy()}
        return (
            self._obs(obs),
            np.frombuffer(rew, dtype=_F32).astype(np.float64),
            np.frombuffer(term, dtype=np.uint8).astype(bool),
            np.frombuffer(trunc, dtype=np.uint8).astype(bool),
            infos,
        )

    def episode_seeds(self):
        """The seed of each sub-environment's current episode."""
        return np.array(self._vec.seeds(), dtype=np.uint64)
