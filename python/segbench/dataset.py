"""The dataset reader: a robomimic-layout HDF5 file (``segbench collect``'s, or a foreign one
whose observation layout is inferred) read by segbench's Rust reader, with the checks
``segbench train`` applies, into numpy arrays."""

import json
import os

import numpy as np

from . import _native


class Demo:
    """One demonstration of ``T`` steps: ``obs`` / ``next_obs`` dicts of ``(T, size)`` float32
    arrays by field, ``actions`` ``(T, 8)``, ``rewards`` ``(T,)``, ``dones`` ``(T,)`` bool,
    ``states`` ``(T, state_dim)`` float64; ``flat_obs`` is ``(T, dim)`` in layout order."""

    def __init__(self, raw, layout):
        self.name = raw["name"]
        t = raw["len"]
        dim = sum(size for _, _, size in layout)
        self.flat_obs = np.frombuffer(raw["obs"], dtype="<f4").reshape(t, dim).copy()
        self.flat_next_obs = np.frombuffer(raw["next_obs"], dtype="<f4").reshape(t, dim).copy()
        self.obs = {name: self.flat_obs[:, s : s + n] for name, s, n in layout}
        self.next_obs = {name: self.flat_next_obs[:, s : s + n] for name, s, n in layout}
        self.actions = np.frombuffer(raw["actions"], dtype="<f4").reshape(t, 8).copy()
        self.rewards = np.frombuffer(raw["rewards"], dtype="<f4").copy()
        self.dones = np.frombuffer(raw["dones"], dtype=np.uint8).astype(bool)
        self.states = np.frombuffer(raw["states"], dtype="<f8").reshape(t, raw["state_dim"]).copy()
        self.model_file = raw["model_file"]

    def __len__(self):
        return len(self.actions)

    def __repr__(self):
        return f"Demo({self.name!r}, {len(self)} steps)"


class Dataset:
    """A whole dataset: ``env_args`` (dict), ``layout`` ``[(name, start, size)]``, ``demos``
    (list of :class:`Demo` in numeric order), ``masks`` (``{"train": [...], "valid": [...]}``)."""

    def __init__(self, raw):
        self.path = raw["path"]
        self.env_args = json.loads(raw["env_args"])
        self.layout = [(n, int(s), int(k)) for n, s, k in raw["layout"]]
        self.layout_inferred = raw["layout_inferred"]
        self.masks = {k: list(v) for k, v in raw["masks"].items()}
        self.skipped_obs_keys = list(raw["skipped_obs_keys"])
        self.demos = [Demo(d, self.layout) for d in raw["demos"]]

    def __len__(self):
        return len(self.demos)

    def __getitem__(self, i):
        return self.demos[i]

    def __repr__(self):
        return f"Dataset({self.path!r}, {len(self)} demos, task {self.env_args.get('segbench_id', self.env_args.get('env_name'))!r})"


def read_dataset(path):
    """Reads ``path``: ``FileNotFoundError`` when it does not exist, ``ValueError`` naming the
    file and the problem when it is not a valid dataset."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"dataset `{path}` does not exist")
    return Dataset(_native.read_dataset(path))
