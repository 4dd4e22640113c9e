"""segbench's native rapier3d robot tasks for Python: Gymnasium environments, scripted experts,
demo collection and the robomimic-layout dataset reader.

Importing the package registers ``segbench/<task>`` with Gymnasium for every native task of the
Rust registry (``segbench.task_ids()``), e.g.::

    import gymnasium as gym, segbench
    env = gym.make("segbench/lift_cube-v0")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())
    envs = gym.make_vec("segbench/lift_cube-v0", num_envs=25, vectorization_mode="vector_entry_point")

The stepping, the experts, ``collect`` and ``read_dataset`` run in Rust (``segbench._native``);
a seeded reset gives the same float32 bits as ``segbench collect`` (demo i uses seed i).
"""

from . import _native
from .dataset import Dataset, Demo, read_dataset
from .env import ACTION_HIGH, ACTION_LOW, Expert, SegbenchEnv
from .vector import SegbenchVectorEnv

__version__ = _native.__version__

__all__ = [
    "ACTION_HIGH",
    "ACTION_LOW",
    "Dataset",
    "Demo",
    "Expert",
    "SegbenchEnv",
    "SegbenchVectorEnv",
    "collect",
    "env_id",
    "read_dataset",
    "register_envs",
    "task_ids",
]

NAMESPACE = "segbench"


def task_ids():
    """The native task ids, in registry order (``lift_cube-v0``, ...)."""
    return list(_native.task_ids())


def env_id(task):
    """The Gymnasium id of a task: ``segbench/<task>``."""
    return f"{NAMESPACE}/{task}"


def collect(task, episodes, out):
    """Runs ``segbench collect``: ``episodes`` successful expert demos of ``task`` (demo i from
    env seed i) into the HDF5 file ``out``. Returns ``{"task", "kept", "attempts", "seeds",
    "path"}``."""
    return _native.collect(task, int(episodes), str(out))


def register_envs():
    """Registers ``segbench/<task>`` for every native task (idempotent; done on import)."""
    import gymnasium

    for task in task_ids():
        gid = env_id(task)
        if gid in gymnasium.registry:
            continue
        _, _, max_steps, _ = _native.Env(task).spec()
        gymnasium.register(
            id=gid,
            entry_point="segbench.env:SegbenchEnv",
            vector_entry_point="segbench.vector:SegbenchVectorEnv",
            kwargs={"task": task},
            max_episode_steps=max_steps,
            # The Rust side reports stepping before reset itself (ValueError with its
            # message); Gymnasium's OrderEnforcing would replace that with its own error.
            order_enforce=False,
        )


register_envs()
