"""Run the benchmark matrix (task x algorithm x labeler x label budget x seed) and write one CSV row per evaluation.

    python -m sb3_icopro.benchmark --mode quick --out benchmarks/results/quick.csv
    python -m sb3_icopro.benchmark --mode full --tasks highway-fast --jobs 2
    python -m sb3_icopro.benchmark --mode full --ray-address auto      # on a Ray cluster (pip install -e ".[cluster]")
    python -m sb3_icopro.benchmark --mode quick --ray-address local --jobs 2  # a one-machine Ray instance, 2 CPUs
    python -m sb3_icopro.benchmark --mode full --tasks pong --commands # the python -m sb3_icopro.train command of each run

Finished runs found in the CSV are skipped, so an interrupted benchmark resumes where it stopped; rows of a run that
did not finish are dropped and the run is made again. Each trained run's SB3 CSV log goes to
``<out's folder>/logs/<out's stem>/<task>_<algo>_<labeler>_<budget>_<seed>/``. The settings of each task are its
entries in zoo_configs/ (:mod:`sb3_icopro.benchmark.tasks`).
"""

from __future__ import annotations

import argparse
import csv
import os
import pathlib
import resource
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from typing import Any, cast

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_icopro.benchmark.commands import print_commands
from sb3_icopro.benchmark.paths import RESULTS, log_folder
from sb3_icopro.benchmark.reports import commit_hash
from sb3_icopro.benchmark.spec import RunSpec, matrix
from sb3_icopro.benchmark.tasks import (
    ALGOS,
    LABELER_AS_POLICY,
    LABELERS,
    MODES,
    TASKS,
    action_noise,
    algo_kwargs,
    labeler_has_policy,
    make_labeler,
    policy_of,
)
from sb3_icopro.benchmark.variants import ALGORITHM_NAMES, ALGORITHMS
from sb3_icopro.callbacks import evaluate_actor
from sb3_icopro.labelers import OracleLabeler

FIELDS = [
    "task",
    "algo",
    "labeler",
    "budget",
    "seed",
    "env_steps",
    "labels_used",
    "corrections",
    "true_return",
    "true_return_std",
    "proxy_return",
    "wall_seconds",
    "peak_memory_mb",
    "commit",
]
KEY_FIELDS = ("task", "algo", "labeler", "budget", "seed")


class EpsilonExpert:
    """The labeler's own policy: the expert, replaced by a uniformly random action with probability ``epsilon``."""

    def __init__(self, expert: Any, n_actions: int, epsilon: float, seed: int) -> None:
        self.expert, self.n_actions, self.epsilon = expert, n_actions, epsilon
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any, info: dict[str, Any]) -> int:
        if self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(self.expert.act(obs[0], info))


class EpsilonBoxExpert:
    """:class:`EpsilonExpert` for Box actions: the expert's action vector, replaced with probability ``epsilon`` by
    one drawn uniformly in the box (what ``benchmarks/expert_scores.py`` measures as the noisy labeler's policy)."""

    def __init__(self, expert: Any, space: gym.spaces.Box, epsilon: float, seed: int) -> None:
        self.expert, self.space, self.epsilon = expert, space, epsilon
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        if self.rng.random() < self.epsilon:
            return self.rng.uniform(self.space.low, self.space.high).astype(self.space.dtype)
        return np.asarray(self.expert.act(obs[0], info), dtype=self.space.dtype)


class GreedyModel:
    """A trained model (the ``oracle`` labeler's) playing as a scripted expert does: ``act(observation, info)``."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> Any:
        action = self.model.predict(observation, deterministic=True)[0]
        return np.asarray(action, dtype=np.float32) if isinstance(self.model.action_space, gym.spaces.Box) else int(action)


def labeler_policy(spec: RunSpec, action_space: gym.spaces.Space) -> EpsilonExpert | EpsilonBoxExpert:
    """The labeler's own policy of a run (:data:`LABELER_AS_POLICY`): its task's expert playing (the trained oracle,
    greedy, for the ``oracle`` labeler), 30% of its actions random for the ``noisy`` labeler.

    :raises ValueError: for a labeler without a policy of its own (a human-error labeler)
    """
    if not labeler_has_policy(spec.labeler):
        raise ValueError(f"The {spec.labeler!r} labeler errs in its answers to queries and has no policy of its own")
    task = TASKS[spec.task]
    if spec.labeler == "oracle":
        algo = ALGOS["icopro-sac" if isinstance(action_space, gym.spaces.Box) else "icopro"]
        oracle = make_labeler(task, algo, spec.labeler, action_space, spec.seed)
        expert: Any = GreedyModel(cast(OracleLabeler, oracle).model)
    else:
        expert = task.make_expert("policy")
    epsilon = 0.3 if spec.labeler == "noisy" else 0.0
    if isinstance(action_space, gym.spaces.Box):
        return EpsilonBoxExpert(expert, action_space, epsilon, spec.seed)
    return EpsilonExpert(expert, int(action_space.n), epsilon, spec.seed)  # type: ignore[attr-defined]


def model_arguments(spec: RunSpec, action_space: gym.spaces.Space) -> tuple[type, Any, dict[str, Any]]:
    """The class, policy and constructor arguments (the env aside) of a trained run on a task whose actions are
    ``action_space``: its zoo entry's (with rl-zoo3's action noise), the algorithm's overrides, the run's labeler,
    label budget and seed."""
    task, algo = TASKS[spec.task], ALGORITHMS[spec.algo]
    kwargs = {**algo_kwargs(task, algo), **action_noise(task, algo, action_space)}
    if algo.uses_labels:
        labeler = make_labeler(task, algo, spec.labeler, action_space, seed=spec.seed)
        kwargs.update(labeler=labeler, max_labels=spec.budget)
    return algo.cls, policy_of(task, algo), {**kwargs, "seed": spec.seed}


def run_one(spec: RunSpec) -> list[dict[str, Any]]:
    """Train one run, evaluating the greedy policy on the true reward every ``eval_every`` env steps."""
    import torch as th

    th.set_num_threads(1)  # parallel runs share the cores
    task = TASKS[spec.task]
    commit = commit_hash()
    eval_env = task.make_env(spec.seed + 10_000, False)
    action_space = eval_env.action_space
    assert isinstance(action_space, gym.spaces.Discrete | gym.spaces.Box), "benchmark tasks have Discrete or Box actions"
    n_episodes, total, every = task.eval_episodes[spec.mode], task.timesteps[spec.mode], task.eval_every[spec.mode]
    rows: list[dict[str, Any]] = []
    start = time.time()

    def row(env_steps: int, labels: int, corrections: int, act: Any) -> None:
        evaluation = evaluate_actor(act, eval_env, n_episodes)
        peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        rows.append(
            dict(
                task=spec.task,
                algo=spec.algo,
                labeler=spec.labeler,
                budget=spec.budget,
                seed=spec.seed,
                env_steps=env_steps,
                labels_used=labels,
                corrections=corrections,
                true_return=round(evaluation.mean_true_reward, 3),
                true_return_std=round(evaluation.std_true_reward, 3),
                proxy_return=round(evaluation.mean_proxy_reward, 3),
                wall_seconds=round(time.time() - start, 1),
                peak_memory_mb=round(peak_kb / 1024, 1),
                commit=commit,
            )
        )

    if spec.algo == LABELER_AS_POLICY:
        policy = labeler_policy(spec, action_space)
        for env_steps in range(every, total + 1, every):
            row(env_steps, 0, 0, policy.act)
        return rows

    cls, model_policy, kwargs = model_arguments(spec, action_space)
    model = cls(model_policy, task.make_env(spec.seed, True), **kwargs)
    if spec.log_folder is not None:
        # SB3's CSV logger: one row per iteration for ICoPro and its baselines, with the diagnostics/ keys.
        from stable_baselines3.common.logger import configure

        shutil.rmtree(spec.log_folder, ignore_errors=True)  # an unfinished run's logs are made again
        model.set_logger(configure(str(spec.log_folder), ["csv"]))

    def greedy(obs: Any, info: dict[str, Any]) -> int | np.ndarray:
        action = model.predict(obs, deterministic=True)[0][0]
        return action if isinstance(action_space, gym.spaces.Box) else int(action)

    def evaluate_model() -> None:
        labels = getattr(model, "n_queried_labels", 0)
        corrections = model.labeled_buffer.n_corrections if hasattr(model, "labeled_buffer") else 0
        row(model.num_timesteps, labels, corrections, greedy)

    model.learn(total, callback=EvaluateBetweenRollouts(every, evaluate_model))
    evaluate_model()
    return rows


class EvaluateBetweenRollouts(BaseCallback):
    """Calls ``evaluate`` at the first rollout start after each multiple of ``every`` env steps.

    At a rollout start the previous rollout's training is done: for ICoPro, the whole iteration.
    """

    def __init__(self, every: int, evaluate: Any) -> None:
        super().__init__()
        self.every, self.evaluate, self.next_at = every, evaluate, every

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self.next_at:
            self.evaluate()
            self.next_at += self.every

    def _on_step(self) -> bool:
        return True


def read_rows(path: pathlib.Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def row_key(row: dict[str, str]) -> tuple[str, ...]:
    return tuple(row[field] for field in KEY_FIELDS)


def prepare_csv(path: pathlib.Path, specs: list[RunSpec]) -> list[RunSpec]:
    """Drop the rows of unfinished runs, rewrite the CSV, and return the runs still to make."""
    final_steps = {spec.task: TASKS[spec.task].timesteps[spec.mode] for spec in specs}
    rows = read_rows(path)
    # A run is finished once it has its final evaluation; rows of tasks outside this matrix are kept as they are.
    done = {row_key(row) for row in rows if int(float(row["env_steps"])) >= final_steps.get(row["task"], 0)}
    kept = [row for row in rows if row_key(row) in done]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(kept)
    return [spec for spec in specs if spec.key not in done]


def append_rows(path: pathlib.Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "a", newline="") as file:
        csv.DictWriter(file, fieldnames=FIELDS).writerows(rows)
        file.flush()
        os.fsync(file.fileno())


def execute(specs: list[RunSpec], jobs: int, ray_address: str | None) -> Iterator[list[dict[str, Any]]]:
    """Run the specs in parallel: local processes (one fresh process per run), or Ray tasks on a cluster."""
    if ray_address:
        yield from execute_on_ray(specs, jobs, ray_address)
        return
    if jobs == 1:
        for spec in specs:
            yield run_one(spec)
        return
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"), max_tasks_per_child=1) as pool:
        futures = [pool.submit(run_one, spec) for spec in specs]
        for future in as_completed(futures):
            yield future.result()


def execute_on_ray(specs: list[RunSpec], jobs: int, address: str) -> Iterator[list[dict[str, Any]]]:
    """Run the specs as Ray tasks, one CPU each, each in a fresh worker process as in the process pool.

    :param address: a running cluster's (``auto``, ``ray://host:10001``), or ``local`` for a one-machine instance
        started here with ``jobs`` CPUs and no dashboard. Ray is shut down once the runs are done.
    """
    if not specs:
        return  # every run finished: no instance to start or cluster to join
    import ray

    if address == "local":  # --jobs CPUs, where Ray would take every core
        ray.init(address="local", num_cpus=jobs, include_dashboard=False)
    else:  # a running cluster keeps its own resources
        ray.init(address=address)
    try:
        remote = ray.remote(num_cpus=1, max_calls=1)(run_one)
        pending = [remote.remote(spec) for spec in specs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mode", choices=MODES, default="quick")
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=None)
    parser.add_argument("--algos", nargs="+", choices=ALGORITHM_NAMES, default=list(ALGORITHM_NAMES))
    parser.add_argument("--labelers", nargs="+", choices=LABELERS, default=None)
    parser.add_argument("--budgets", nargs="+", type=int, default=None, help="label budgets (max_labels)")
    parser.add_argument("--seeds", nargs="+", type=int, default=None)
    parser.add_argument("--out", type=pathlib.Path, default=None)
    parser.add_argument(
        "--logs",
        type=pathlib.Path,
        default=None,
        help="folder for each run's SB3 CSV logs (default: <out's folder>/logs/<out's stem>/); diagnostics are read from them",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs on this machine")
    parser.add_argument(
        "--ray-address",
        default=None,
        help="run on a Ray cluster: ray.init(address=...); 'local' starts a one-machine instance with --jobs CPUs",
    )
    parser.add_argument(
        "--commands",
        action="store_true",
        help="print the python -m sb3_icopro.train command that trains each run's model, and run nothing",
    )
    args = parser.parse_args(argv)

    defaults = {
        "smoke": (["cartpole-zero"], ["expert"], [200], [0]),
        "quick": (["cartpole-zero"], ["expert", "noisy"], [300], [0, 1, 2]),
        "full": (["cartpole-zero", "highway-fast"], ["expert", "noisy"], [500], [0, 1, 2]),
        "long": (["highway-fast"], ["expert"], [500], [0, 1, 2]),
    }[args.mode]
    tasks = args.tasks or defaults[0]
    labelers = args.labelers or defaults[1]
    budgets: list[int | None] = list(args.budgets or defaults[2])
    seeds = args.seeds if args.seeds is not None else defaults[3]
    out = args.out or RESULTS / f"{args.mode}.csv"

    logs = args.logs or log_folder(out)
    specs = matrix(args.mode, tasks, args.algos, labelers, budgets, seeds, str(logs))
    if args.commands:
        print_commands(specs)
        return
    todo = prepare_csv(out, specs)
    print(f"{len(specs)} runs in the matrix, {len(specs) - len(todo)} already finished in {out}, {len(todo)} to run")
    from tqdm.rich import tqdm

    with tqdm(total=len(todo), desc="runs") as progress:
        for rows in execute(todo, args.jobs, args.ray_address):
            append_rows(out, rows)
            progress.update(1)
    print(f"results: {out}")


if __name__ == "__main__":
    main()
