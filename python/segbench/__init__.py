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
    "make",
    "make_vec",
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


def canonical(task):
    """The registered id of a task id or bare name (``lift_cube`` -> ``lift_cube-v0``); an
    unknown one is a ``ValueError`` listing the native ids (Gymnasium's own lookup does not)."""
    return _native.Env(task).spec()[0]


def make(task, **kwargs):
    """``gymnasium.make`` of a native task by id or bare name, with segbench's error for an
    unknown one."""
    import gymnasium

    return gymnasium.make(env_id(canonical(task)), **kwargs)


def make_vec(task, num_envs, **kwargs):
    """``gymnasium.make_vec`` of a native task: ``num_envs`` envs stepped in Rust in one call."""
    import gymnasium

    kwargs.setdefault("vectorization_mode", "vector_entry_point")
    return gymnasium.make_vec(env_id(canonical(task)), num_envs=num_envs, **kwargs)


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
