"""How well can the task's network imitate the expert at all? Behaviour cloning on the expert's own states.

    python benchmarks/bc_ceiling.py --task highway-fast-20k --labels 1000 3000 10000 --out benchmarks/results/bc_ceiling.json

ICoPro's labels lie on the agent's states, a few per segment. This measures the ceiling that leaves out: the expert
drives the task's training env for ``max(--labels)`` steps, and a fresh copy of the task's ICoPro network (same
seed, same settings) is fitted by ICoPro's own finetune phase (large-margin loss, the task's learning rate, epochs
and target accuracy) to the first N of those states, each labelled with the expert's action. Each fitted network's
greedy policy is then scored on the benchmark's evaluation episodes (``run.evaluate``, the same seeds as a run's),
beside the expert's own score on them. If the network cannot reach the expert's return from many labels on the
expert's own states, the gap to the expert is the network's (or the observation's), not the corrections'.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from typing import Any

import numpy as np
import torch as th

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from run import RunSpec, commit_hash, evaluate, model_arguments, write_report
from tasks import TASKS


def expert_states(task_name: str, seed: int, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``n`` states of the expert driving the task's training env, its action in each, and its mean true return."""
    from sb3_icopro.envs import TRUE_REWARD_KEY

    task = TASKS[task_name]
    venv = task.make_env(seed, True)
    expert = task.make_expert("policy")
    observations, actions, returns = [], [], []
    obs = venv.reset()
    info = venv.unwrapped.reset_infos[0]  # type: ignore[attr-defined]
    episode_return = 0.0
    while len(actions) < n:
        action = int(expert.act(obs[0], info))
        observations.append(obs[0].copy())
        actions.append(action)
        obs, _, dones, infos = venv.step(np.array([action]))
        episode_return += float(infos[0][TRUE_REWARD_KEY])
        info = venv.unwrapped.reset_infos[0] if dones[0] else infos[0]  # type: ignore[attr-defined]
        if dones[0]:
            returns.append(episode_return)
            episode_return = 0.0
    venv.close()
    return np.stack(observations), np.array(actions, dtype=np.int64), float(np.mean(returns)) if returns else float("nan")


def fit_and_score(task_name: str, seed: int, observations: np.ndarray, actions: np.ndarray, n_episodes: int) -> dict[str, Any]:
    """A fresh ICoPro network of the task fitted to the labels by the finetune phase, scored on the true return."""
    from stable_baselines3.common.logger import Logger

    task = TASKS[task_name]
    env = task.make_env(seed, True)
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    cls, policy, kwargs = model_arguments(RunSpec(task_name, "icopro", "expert", len(actions), seed, "full"), n_actions)
    kwargs.update(labeler=None, queries_per_iteration=0, labeled_buffer_size=max(len(actions), 1))
    model = cls(policy, env, **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))  # the finetune phase's figures, read below
    model.labeled_buffer.add(observations, actions, is_correction=np.ones(len(actions), dtype=bool))
    start = time.perf_counter()
    model.finetune_phase()
    fit_seconds = time.perf_counter() - start
    values = model.logger.name_to_value
    eval_env = task.make_env(seed + 10_000, False)

    def greedy(obs: Any, info: dict[str, Any]) -> int:
        return int(model.predict(obs, deterministic=True)[0][0])

    true_return, true_std, _ = evaluate(greedy, eval_env, n_episodes)
    return {
        "labels": len(actions),
        "finetune_accuracy": round(float(values["train/finetune_accuracy"]), 4),
        "finetune_epochs": int(values["train/finetune_epochs"]),
        "fit_seconds": round(fit_seconds, 1),
        "true_return": round(true_return, 3),
        "true_return_std": round(true_std, 3),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="highway-fast-20k", choices=sorted(TASKS))
    parser.add_argument("--labels", type=int, nargs="+", default=[1000, 3000, 10000], help="label counts to fit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default: the task's, full mode)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    task = TASKS[args.task]
    n_episodes = args.episodes or task.eval_episodes["full"]
    observations, actions, expert_return = expert_states(args.task, args.seed, max(args.labels))

    def expert_act(obs: Any, info: dict[str, Any]) -> int:
        return int(expert.act(obs[0], info))

    expert = task.make_expert("policy")
    expert_eval, expert_std, _ = evaluate(expert_act, task.make_env(args.seed + 10_000, False), n_episodes)
    report: dict[str, Any] = {
        "task": args.task,
        "seed": args.seed,
        "commit": commit_hash(),
        "evaluation_episodes": n_episodes,
        "expert_true_return": round(expert_eval, 3),
        "expert_true_return_std": round(expert_std, 3),
        "expert_return_while_collecting": round(expert_return, 3),
        "expert_action_counts": np.bincount(actions, minlength=int(actions.max()) + 1).tolist(),
        "fits": [],
    }
    for n in sorted(args.labels):
        fit = fit_and_score(args.task, args.seed, observations[:n], actions[:n], n_episodes)
        print(fit, flush=True)
        report["fits"].append(fit)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
