"""The Gymnasium side of the segbench package: every registered native task through
``gymnasium.make`` and Gymnasium's own env checker, seeded determinism, experts, the vector env
against single envs, and bad input crossing the boundary as Python exceptions."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import segbench
from segbench import _native

TASKS = segbench.task_ids()


def test_every_native_registry_task_is_registered():
    # The ids come from the Rust registry, not a list kept here.
    assert "lift_cube-v0" in TASKS and len(TASKS) >= 11
    assert not any(t.startswith("robosuite") for t in TASKS)
    for task in TASKS:
        assert segbench.env_id(task) in gym.registry, task


@pytest.mark.parametrize("task", TASKS)
def test_gymnasium_env_checker_passes(task):
    env = gym.make(segbench.env_id(task))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # Unbounded observation boxes are the only thing the checker may warn about.
    unexpected = [str(w.message) for w in caught if "infinity" not in str(w.message)
                  and "normalized" not in str(w.message) and "symmetric" not in str(w.message)]
    assert not unexpected, unexpected


@pytest.mark.parametrize("task", TASKS)
def test_spaces_name_the_layout_fields(task):
    env = gym.make(segbench.env_id(task)).unwrapped
    assert isinstance(env.observation_space, gym.spaces.Dict)
    names = [n for n, _ in env.obs_layout]
    assert names[:3] == ["eef_pos", "eef_quat", "gripper"]
    assert set(env.observation_space.spaces) == set(names)
    for name, size in env.obs_layout:
        assert env.observation_space[name].shape == (size,)
    assert env.action_space.shape == (8,) and env.action_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    assert obs in env.observation_space and info["seed"] == 3


def run_expert(env, seed):
    obs, _ = env.reset(seed=seed)
    frames = [obs]
    for _ in range(env.unwrapped.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())
        frames.append(obs)
        if terminated or truncated:
            return frames, info["success"]
    raise AssertionError("episode did not end at the horizon")


@pytest.mark.parametrize("task", TASKS)
def test_the_expert_solves_the_task_through_gymnasium(task):
    env = gym.make(segbench.env_id(task))
    _, success = run_expert(env, seed=0)
    assert success, task


def test_same_seed_same_bits_and_seeds_differ():
    env = gym.make("segbench/lift_cube-v0")
    a, _ = run_expert(env, 7)
    b, _ = run_expert(env, 7)
    c, _ = run_expert(env, 8)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for k in x:
            assert x[k].tobytes() == y[k].tobytes()
    assert a[0]["object_pos"].tobytes() != c[0]["object_pos"].tobytes()
    # An unseeded reset after a seeded one is reproducible too (seed drawn from np_random).
    env.reset(seed=11)
    o1, i1 = env.reset()
    env.reset(seed=11)
    o2, i2 = env.reset()
    assert i1["seed"] == i2["seed"] and o1["object_pos"].tobytes() == o2["object_pos"].tobytes()


def test_expert_object_and_plan():
    env = segbench.SegbenchEnv("lift_cube")
    obs, _ = env.reset(seed=0)
    expert = env.expert()
    assert isinstance(expert, segbench.Expert)
    kp = expert.planned_keyposes()
    assert kp.shape == (2, 8)
    a = expert.act(obs)
    assert a.shape == (8,) and a.dtype == np.float32


def hold_action(obs):
    return np.concatenate([obs["eef_pos"], obs["eef_quat"], obs["gripper"]]).astype(np.float32)


def test_vector_env_matches_single_envs_bit_for_bit_with_autoreset():
    n = 4
    venv = gym.make_vec("segbench/reach_target-v0", num_envs=n, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, segbench.SegbenchVectorEnv)
    assert venv.num_envs == n and venv.single_action_space.shape == (8,)
    obs, info = venv.reset(seed=100)
    assert list(info["seed"]) == [100, 101, 102, 103]
    singles = [segbench.SegbenchEnv("reach_target") for _ in range(n)]
    sobs = [s.reset(seed=100 + i)[0] for i, s in enumerate(singles)]
    for i in range(n):
        for k in obs:
            assert obs[k][i].tobytes() == sobs[i][k].tobytes()
    # Hold the start pose: never succeeds, so every sub-env truncates at the horizon together.
    actions = np.stack([hold_action(o) for o in sobs])
    horizon = singles[0].max_episode_steps
    for t in range(horizon):
        obs, rew, term, trunc, info = venv.step(actions)
        for i, s in enumerate(singles):
            o, r, te, tr, inf = s.step(actions[i])
            for k in obs:
                assert obs[k][i].tobytes() == o[k].tobytes(), (t, i, k)
            assert (rew[i], term[i], trunc[i], info["success"][i]) == (r, te, tr, inf["success"])
    assert trunc.all() and not term.any()
    # Next step: autoreset, each sub-env's next episode seed is s_i + N.
    obs, rew, term, trunc, info = venv.step(actions)
    assert info["autoreset"].all() and not trunc.any() and not rew.any()
    assert list(venv.unwrapped.episode_seeds()) == [100 + i + n for i in range(n)]
    for i, s in enumerate(singles):
        o, _ = s.reset(seed=100 + i + n)
        for k in obs:
            assert obs[k][i].tobytes() == o[k].tobytes()


def test_vector_env_seed_list_and_bad_input():
    venv = segbench.SegbenchVectorEnv("lift_cube", num_envs=3)
    with pytest.raises(ValueError, match="step called before reset"):
        venv.step(np.zeros((3, 8), dtype=np.float32))
    obs, info = venv.reset(seed=[5, 9, 2])
    assert list(info["seed"]) == [5, 9, 2]
    with pytest.raises(ValueError, match=r"action has shape \(2, 8\), expected \(3, 8\)"):
        venv.step(np.zeros((2, 8), dtype=np.float32))
    bad = np.stack([hold_action({k: v[i] for k, v in obs.items()}) for i in range(3)])
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite action component 2: NaN"):
        venv.step(bad)
    with pytest.raises(ValueError, match="2 seeds for 3 environments"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"num_envs: 0 \(accepted"):
        segbench.SegbenchVectorEnv("lift_cube", num_envs=0)


def test_unknown_ids_list_the_registered_ones():
    with pytest.raises(ValueError) as e:
        segbench.SegbenchEnv("nope")
    msg = str(e.value)
    assert "nope" in msg and all(t in msg for t in TASKS), msg
    with pytest.raises(ValueError, match="robosuite"):
        segbench.SegbenchEnv("robosuite_lift-v0")
    # Gymnasium's own lookup names the id but not the alternatives; segbench.make lists them.
    with pytest.raises(gym.error.Error, match="nope"):
        gym.make("segbench/nope-v0")
    with pytest.raises(ValueError, match="unknown task `nope` .known: reach_target-v0, push_button-v0"):
        segbench.make("nope")
    with pytest.raises(ValueError, match="unknown task `nope`"):
        segbench.make_vec("nope", 2)


def test_make_helpers_accept_bare_names():
    env = segbench.make("lift_cube")
    assert env.spec.id == "segbench/lift_cube-v0"
    venv = segbench.make_vec("lift_cube", 2)
    assert isinstance(venv.unwrapped, segbench.SegbenchVectorEnv) and venv.num_envs == 2


def test_misuse_raises_value_error_with_the_rust_message():
    env = gym.make("segbench/lift_cube-v0")
    with pytest.raises(ValueError, match="^step called before reset$"):
        env.step(np.zeros(8, dtype=np.float32))
    with pytest.raises(ValueError, match="call reset"):
        segbench.SegbenchEnv("lift_cube").expert_action()
    obs, _ = env.reset(seed=0)
    a = hold_action(obs)
    nan = a.copy()
    nan[4] = math.nan
    with pytest.raises(ValueError, match="non-finite action component 4: NaN"):
        env.step(nan)
    with pytest.raises(ValueError, match=r"action has shape \(7,\), expected \(8,\)"):
        env.step(a[:7])
    with pytest.raises(ValueError, match=r"action has shape \(2, 4\), expected \(8,\)"):
        env.step(a.reshape(2, 4))
    zero_quat = a.copy()
    zero_quat[3:7] = 0
    with pytest.raises(RuntimeError, match="quaternion norm"):
        env.step(zero_quat)
    # The errors did not end the episode.
    env.step(a)


def test_after_the_end_is_an_error():
    env = segbench.SegbenchEnv("reach_target")
    obs, _ = env.reset(seed=0)
    a = hold_action(obs)
    for _ in range(env.max_episode_steps):
        _, _, term, trunc, _ = env.step(a)
    assert trunc and not term
    with pytest.raises(ValueError, match="after the episode ended"):
        env.step(a)


def test_a_rust_panic_is_a_python_exception():
    with pytest.raises(RuntimeError, match=r"Rust panic\) in _panic_for_test: boom"):
        _native._panic_for_test("boom")
    # The interpreter and the module still work afterwards.
    assert segbench.task_ids() == TASKS


def test_bad_render_mode_names_the_accepted_ones():
    with pytest.raises(ValueError, match="render_mode: 'human' .accepted: None"):
        segbench.SegbenchEnv("lift_cube", render_mode="human")


def test_the_rust_vector_env_seeds_like_gymnasiums_sync_vector_env():
    # Same seed convention (sub-env i gets seed + i), so switching vectorization_mode between
    # "sync" and "vector_entry_point" keeps every episode.
    sync = gym.make_vec("segbench/package-v0", num_envs=3, vectorization_mode="sync")
    rust = segbench.make_vec("package", 3)
    a, _ = sync.reset(seed=42)
    b, _ = rust.reset(seed=42)
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k
    actions = np.concatenate([a["eef_pos"], a["eef_quat"], a["gripper"]], axis=1)
    for _ in range(5):
        a, ra, ta, tra, _ = sync.step(actions)
        b, rb, tb, trb, _ = rust.step(actions)
        for k in a:
            assert a[k].tobytes() == b[k].tobytes(), k
        assert (ra == rb).all() and (ta == tb).all() and (tra == trb).all()
