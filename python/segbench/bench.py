"""Steps per second of a native task from Python, the figure ``segbench bench envs`` puts next
to the Rust one: ``python -m segbench.bench --task lift_cube-v0 --episodes 3 --num-envs 25``.

Like the Rust bench, the expert's actions are recorded first and then replayed, so the time is
``step`` alone (here: the Python call, the Gymnasium wrappers ``gymnasium.make`` adds, the
float32 round trip and the Rust step). ``single``: one ``gymnasium.make`` env over demo seeds
0..episodes-1. ``vector``: ``num_envs`` sub-envs stepped in lockstep by one ``SegbenchVectorEnv.step`` per
control step, ``episodes`` rounds (round r: seeds rN..rN+N-1), each for as many steps as its
shortest recorded episode (so no sub-env resets inside the timed loop); steps counted = N x
lockstep steps. Prints one
JSON object (wall and process CPU time rates; reset time per sub-env).
"""

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np

import segbench


def record(task, seed):
    env = segbench.SegbenchEnv(task)
    env.reset(seed=seed)
    actions = []
    while True:
        a = env.expert_action()
        actions.append(a)
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            return actions


def rates(steps, wall, cpu):
    return {"steps": steps, "steps_per_s": steps / max(wall, 1e-9), "cpu_steps_per_s": steps / max(cpu, 1e-9)}


def bench_single(task, episodes):
    recorded = [(seed, record(task, seed)) for seed in range(episodes)]
    env = gym.make(segbench.env_id(task))
    steps, wall, cpu, reset_s = 0, 0.0, 0.0, 0.0
    for seed, actions in recorded:
        r0 = time.perf_counter()
        env.reset(seed=seed)
        reset_s += time.perf_counter() - r0
        w0, c0 = time.perf_counter(), time.process_time()
        for a in actions:
            env.step(a)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        steps += len(actions)
    out = rates(steps, wall, cpu)
    out["reset_ms"] = reset_s * 1e3 / len(recorded)
    return out


def bench_vector(task, num_envs, rounds):
    venv = gym.make_vec(segbench.env_id(task), num_envs=num_envs, vectorization_mode="vector_entry_point")
    steps, wall, cpu, reset_s = 0, 0.0, 0.0, 0.0
    for r in range(rounds):
        seeds = list(range(r * num_envs, (r + 1) * num_envs))
        recorded = [record(task, seed) for seed in seeds]
        length = min(len(a) for a in recorded)
        batches = [np.stack([a[t] for a in recorded]) for t in range(length)]
        r0 = time.perf_counter()
        venv.reset(seed=seeds)
        reset_s += time.perf_counter() - r0
        w0, c0 = time.perf_counter(), time.process_time()
        for actions in batches:
            venv.step(actions)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        steps += num_envs * length
    out = rates(steps, wall, cpu)
    out["num_envs"] = num_envs
    out["reset_ms"] = reset_s * 1e3 / (rounds * num_envs)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="lift_cube-v0")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--num-envs", type=int, default=25)
    args = p.parse_args(argv)
    if args.episodes < 1 or args.num_envs < 1:
        p.error(f"--episodes {args.episodes} / --num-envs {args.num_envs}: both must be >= 1")
    result = {
        "task": segbench.SegbenchEnv(args.task).task_id,
        "python": sys.version.split()[0],
        "segbench": segbench.__version__,
        "single": bench_single(args.task, args.episodes),
        "vector": bench_vector(args.task, args.num_envs, args.episodes),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
