"""The calls the Rust bridge (segbench-envs, feature ``python``) makes, on any environment.

Rust stays small by talking only to :class:`EnvHandle` and :class:`ExpertHandle`, which turn
a Gymnasium-style environment into fixed shapes: observations and simulator states as
little-endian float32 ``bytes`` (one copy, no per-element conversion), actions as a list of 8
floats. Protocol errors (a wrong tuple, a wrong observation size, a missing ``success``) raise
here with a message naming what was expected, and reach Rust as a Python traceback.

An environment plugged in as ``python:<module>:<Class>`` is built with no arguments and must
provide:

* ``reset(seed=int)`` returning ``obs`` or ``(obs, info)``;
* ``step(action)`` with ``action`` segbench's 8-d absolute pose ``[x, y, z, qx, qy, qz, qw,
  gripper]`` (a float64 numpy array), returning ``(obs, reward, terminated, truncated, info)``
  with ``info["success"]``;
* the horizon as ``max_episode_steps`` (or Gymnasium's ``spec.max_episode_steps``).

Optional: ``obs_layout`` (list of ``(name, size)``; default one field ``state`` sized from
``observation_space.shape`` or the first observation), ``control_hz`` (default
``metadata["render_fps"]``, else 20), ``sim_state()``, ``make_expert()`` (an object with
``act(obs) -> action`` and optionally ``planned_keyposes()`` and ``is_done()``),
``set_terminate_on_success(bool)`` (return True if honoured), ``env_args()`` (a JSON-able dict).
"""

import importlib
import json

import numpy as np

ACTION_DIM = 8
DEFAULT_CONTROL_HZ = 20.0


def _f32_bytes(x, what):
    try:
        a = np.asarray(x, dtype="<f4").reshape(-1)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{what} must be a numeric array, got {type(x).__name__}: {e}") from e
    return a.tobytes()


def _obs_size(env):
    space = getattr(env, "observation_space", None)
    shape = getattr(space, "shape", None)
    if shape:
        return int(np.prod(shape))
    return None


class EnvHandle:
    """Wraps one environment for the Rust side.

    Args:
        env: the environment object.
        name: how errors refer to it (the segbench task id).
    """

    def __init__(self, env, name):
        self.env = env
        self.name = name
        self.max_steps = self._max_steps()
        self.control_hz = self._control_hz()
        layout = getattr(env, "obs_layout", None)
        if layout is None:
            n = _obs_size(env)
            self.layout = None if n is None else [("state", n)]
        else:
            self.layout = [(str(k), int(v)) for k, v in layout]
        self.has_expert = callable(getattr(env, "make_expert", None))
        self.has_sim_state = callable(getattr(env, "sim_state", None))

    def _max_steps(self):
        env = self.env
        n = getattr(env, "max_episode_steps", None)
        if n is None:
            n = getattr(getattr(env, "spec", None), "max_episode_steps", None)
        if n is None:
            raise AttributeError(
                f"{self.name}: the environment must state its horizon as `max_episode_steps` "
                "(or Gymnasium's spec.max_episode_steps)"
            )
        n = int(n)
        if n <= 0:
            raise ValueError(f"{self.name}: max_episode_steps must be positive, got {n}")
        return n

    def _control_hz(self):
        hz = getattr(self.env, "control_hz", None)
        if hz is None:
            hz = (getattr(self.env, "metadata", None) or {}).get("render_fps")
        return float(DEFAULT_CONTROL_HZ if hz is None else hz)

    def spec(self):
        """``(layout or None, max_steps, control_hz, has_expert)``; a None layout is fixed at the first reset."""
        return self.layout, self.max_steps, self.control_hz, self.has_expert

    def _check_obs(self, obs, where):
        b = _f32_bytes(obs, f"{self.name}: observation from {where}")
        n = len(b) // 4
        if self.layout is None:
            self.layout = [("state", n)]
        want = sum(size for _, size in self.layout)
        if n != want:
            raise ValueError(f"{self.name}: {where} returned {n} observation values; the layout has {want}")
        return b

    def _state(self):
        if not self.has_sim_state:
            return b""
        return _f32_bytes(self.env.sim_state(), f"{self.name}: sim_state()")

    def reset(self, seed):
        """Starts an episode; returns ``(obs bytes, sim state bytes)``."""
        out = self.env.reset(seed=int(seed))
        obs = out[0] if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict) else out
        return self._check_obs(obs, "reset"), self._state()

    def reset_to_state(self, seed, state):
        """Starts an episode at a recorded simulator state (float64 bytes) if the env has
        ``reset_to_state(state, seed=...)``; returns what :meth:`reset` returns."""
        f = getattr(self.env, "reset_to_state", None)
        if not callable(f):
            raise NotImplementedError(f"{self.name}: the environment has no reset_to_state(state, seed)")
        out = f(np.frombuffer(state, dtype=np.float64), seed=int(seed))
        obs = out[0] if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict) else out
        return self._check_obs(obs, "reset_to_state"), self._state()

    def step(self, action):
        """One step; returns ``(obs, reward, terminated, truncated, success, state)``."""
        out = self.env.step(np.asarray(action, dtype=np.float64))
        if not (isinstance(out, tuple) and len(out) == 5):
            raise TypeError(
                f"{self.name}: step must return (obs, reward, terminated, truncated, info), "
                f"got {type(out).__name__} of length {len(out) if hasattr(out, '__len__') else '?'}"
            )
        obs, reward, terminated, truncated, info = out
        if not isinstance(info, dict) or "success" not in info:
            raise KeyError(f"{self.name}: step's info must be a dict with a 'success' entry")
        return (
            self._check_obs(obs, "step"),
            float(reward),
            bool(terminated),
            bool(truncated),
            bool(info["success"]),
            self._state(),
        )

    def set_terminate_on_success(self, terminate):
        """Forwards to the env's ``set_terminate_on_success`` if it has one; returns whether honoured."""
        f = getattr(self.env, "set_terminate_on_success", None)
        return bool(f(bool(terminate))) if callable(f) else False

    def layout_now(self):
        """The observation layout (known after the first reset at the latest)."""
        return self.layout

    def make_expert(self):
        """An :class:`ExpertHandle` for the current episode."""
        if not self.has_expert:
            raise AttributeError(f"{self.name}: the environment has no make_expert()")
        return ExpertHandle(self.env.make_expert(), self.name)

    def env_args(self):
        """The environment's own ``env_args()`` as a JSON string, or None."""
        f = getattr(self.env, "env_args", None)
        return None if not callable(f) else json.dumps(f())


class ExpertHandle:
    """Wraps one expert: observations in as float lists, actions out as 8 floats."""

    def __init__(self, expert, name):
        self.expert = expert
        self.name = name

    def act(self, obs):
        """Next action, then the keyposes and whether the plan is done:
        ``(8 floats, list of 8-float lists, bool)`` in one call."""
        a = np.asarray(self.expert.act(np.asarray(obs, dtype=np.float64)), dtype=np.float64).reshape(-1)
        if a.size != ACTION_DIM:
            raise ValueError(f"{self.name}: expert returned {a.size} action values, expected {ACTION_DIM}")
        return a.tolist(), self.planned_keyposes(), self.is_done()

    def is_done(self):
        """The expert's ``is_done()`` (its whole plan executed); False if it has none."""
        f = getattr(self.expert, "is_done", None)
        return bool(f()) if callable(f) else False

    def planned_keyposes(self):
        """Keyposes as a list of 8-float lists (empty if the expert does not report them)."""
        f = getattr(self.expert, "planned_keyposes", None)
        if not callable(f):
            return []
        out = []
        for k in f():
            k = np.asarray(k, dtype=np.float64).reshape(-1)
            if k.size != ACTION_DIM:
                raise ValueError(f"{self.name}: keypose with {k.size} values, expected {ACTION_DIM}")
            out.append(k.tolist())
        return out


def make(module, cls, kwargs_json, name):
    """Imports ``module``, builds ``cls(**kwargs)`` and wraps it in an :class:`EnvHandle`."""
    mod = importlib.import_module(module)
    try:
        ctor = getattr(mod, cls)
    except AttributeError:
        public = sorted(n for n in dir(mod) if not n.startswith("_") and isinstance(getattr(mod, n), type))
        raise AttributeError(f"module {module!r} has no class {cls!r}; its classes: {', '.join(public)}") from None
    kwargs = json.loads(kwargs_json) if kwargs_json else {}
    return EnvHandle(ctor(**kwargs), name)

