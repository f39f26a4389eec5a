"""What ICoPro costs next to SB3's DQN: same env, same collection, same number of propagation gradient steps.

    python benchmarks/cost.py --task cartpole-zero --out benchmarks/results/cost_cartpole-zero.json
    python benchmarks/cost.py --task pong --iterations 3 --out benchmarks/results/cost_pong.json
    python benchmarks/cost.py --task pong --iterations 2 --compare-buffers --out benchmarks/results/cost_pong_buffers.json
    python benchmarks/cost.py --task freeway --whole-run --out benchmarks/results/cost_whole_run_freeway.json
    python benchmarks/cost.py --task freeway --whole-run --algos dqn icopro-ft-reference   # the reference finetune

``--whole-run`` trains each of ``--algos`` (default: ``dqn`` and ``icopro``, any name the benchmark knows) as the
benchmark does (the task's zoo entries, the expert labeler and label budget of the tables, seed 0), for the task's
whole run (its ``n_timesteps``), without evaluations, one after the other in fresh processes; it reports each run's
wall time per env step and its split (collection; query, finetune, target sync and propagation, or DQN's train),
gradient steps, finetune share and peak memory, and the ratio of each to the first algorithm's.

The task's own ICoPro settings are used (its entry in zoo_configs/icopro.yml, see sb3_icopro/benchmark/tasks.py), with a fixed
number of propagation gradient steps. Both are measured by this one command, one after the other, each in a fresh
process (so each peak memory is its own). DQN is configured to collect the same iterations
(``train_freq = steps_per_iteration``) and make the same gradient steps per iteration as ICoPro's propagation phase;
ICoPro's finetune phase comes on top and is reported apart.

``--replay-buffer`` picks the replay buffer of both: ``sb3`` (SB3's ``NStepReplayBuffer``, the default) or
``frames`` (:class:`~sb3_icopro.common.frame_buffer.FrameStackReplayBuffer`, image tasks only).
``--compare-buffers`` measures ICoPro alone, with SB3's buffer and then with the frame buffer, and reports the
ratio of their times and whether the two trained networks are equal to the bit (same seed: they should be).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import pathlib
import platform
import resource
import statistics
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.logger import configure

from sb3_icopro import ICoPro, OracleLabeler
from sb3_icopro.benchmark.paths import log_folder
from sb3_icopro.benchmark.reports import commit_hash, write_report
from sb3_icopro.benchmark.run import ALGORITHMS, model_arguments
from sb3_icopro.benchmark.spec import RunSpec
from sb3_icopro.benchmark.tasks import ALGOS, TASKS, algo_kwargs, policy_of
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer

PHASES = ("query_labels", "finetune_phase", "sync_target_network", "propagation_phase")
REPLAY_BUFFERS = ("sb3", "frames")
RATIO_KEYS = ("seconds_per_env_step", "seconds_per_gradient_step", "cpu_seconds_per_gradient_step", "peak_rss_mb")


def timed(model: Any, names: tuple[str, ...], seconds: dict[str, float], cpu_seconds: dict[str, float]) -> None:
    """Wrap ``model``'s methods so their wall time adds up in ``seconds`` and their CPU time in ``cpu_seconds``."""
    for name in names:
        method = getattr(model, name)

        @functools.wraps(method)
        def wrapper(*args: Any, _method: Any = method, _name: str = name, **kwargs: Any) -> Any:
            start, cpu_start = time.perf_counter(), time.process_time()
            try:
                return _method(*args, **kwargs)
            finally:
                seconds[_name] += time.perf_counter() - start
                cpu_seconds[_name] += time.process_time() - cpu_start

        setattr(model, name, wrapper)


def parameters_digest(model: Any) -> str:
    """SHA-256 of the Q-network's parameters, bit for bit."""
    digest = hashlib.sha256()
    for name, tensor in model.q_net.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().numpy().tobytes())
    return digest.hexdigest()


def measure(
    algo: str,
    task_name: str,
    iterations: int,
    gradient_steps: int,
    seed: int,
    task_encoder: bool = True,
    replay_buffer: str = "sb3",
    torch_threads: int | None = None,
) -> dict[str, Any]:
    if torch_threads is not None:
        th.set_num_threads(torch_threads)
    task = TASKS[task_name]
    params = algo_kwargs(task, ALGOS["icopro"])  # the task's zoo entry for ICoPro
    policy = policy_of(task, ALGOS["icopro"])
    policy_kwargs = params.pop("policy_kwargs", None)
    steps = params["steps_per_iteration"]
    common: dict[str, Any] = dict(learning_rate=1e-4, batch_size=128, gamma=0.99, seed=seed, buffer_size=params["buffer_size"])
    if task_encoder and policy_kwargs:
        common["policy_kwargs"] = policy_kwargs
    if replay_buffer == "frames":
        common["replay_buffer_class"] = FrameStackReplayBuffer
        common["replay_buffer_kwargs"] = dict(n_stack=4, n_steps=params["n_steps"], gamma=0.99)
    elif algo == "icopro":
        common["replay_buffer_class"] = NStepReplayBuffer  # ICoPro would choose the frame buffer for stacked frames
    seconds: dict[str, float] = defaultdict(float)
    cpu_seconds: dict[str, float] = defaultdict(float)
    if algo == "icopro":
        kwargs = {**params, "gradient_steps": gradient_steps, **common}
        labeler = OracleLabeler(task.make_expert("labeler"))
        model: Any = ICoPro(policy, task.make_env(seed, True), labeler=labeler, **kwargs)
        timed(model, PHASES, seconds, cpu_seconds)
    else:
        model = DQN(
            policy,
            task.make_env(seed, True),
            train_freq=(steps, "step"),
            gradient_steps=gradient_steps,
            learning_starts=0,
            target_update_interval=steps,
            n_steps=params["n_steps"],
            exploration_initial_eps=0.001,
            exploration_final_eps=0.001,
            **common,
        )
        timed(model, ("train",), seconds, cpu_seconds)
    start = time.perf_counter()
    model.learn(iterations * steps)
    total = time.perf_counter() - start
    training = sum(seconds.values())
    return {
        "algo": algo,
        "replay_buffer": type(model.replay_buffer).__name__,
        "parameters_sha256": parameters_digest(model),
        "features_extractor": type(model.q_net.features_extractor).__name__,
        "env_steps": model.num_timesteps,
        "gradient_steps": model._n_updates,
        "finetune_gradient_steps": getattr(model, "n_finetune_updates", 0),
        "labels": len(model.labeled_buffer) if hasattr(model, "labeled_buffer") else 0,
        "total_seconds": round(total, 2),
        "collection_seconds": round(total - training, 2),
        "phase_seconds": {name: round(value, 2) for name, value in seconds.items()},
        "seconds_per_env_step": total / model.num_timesteps,
        "seconds_per_gradient_step": seconds.get("propagation_phase", seconds.get("train", 0.0)) / max(model._n_updates, 1),
        # CPU time of the process (all its threads): what the step costs, whatever else the machine runs.
        "cpu_seconds_per_gradient_step": cpu_seconds.get("propagation_phase", cpu_seconds.get("train", 0.0))
        / max(model._n_updates, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def measure_whole_run(algo: str, task_name: str, seed: int, log_folder: pathlib.Path | None = None) -> dict[str, Any]:
    """Train ``algo`` on ``task_name`` for its whole run, as the benchmark does (its ``full`` mode, the expert labeler),
    without evaluations, and time each phase; with ``log_folder``, SB3's CSV log of the run goes there (one row per
    iteration: ``train/finetune_updates``, ``train/finetune_seconds``, ``labels/total``, ...)."""
    th.set_num_threads(1)  # as the benchmark runs
    task = TASKS[task_name]
    budget = task.entry(ALGOS["icopro"].config).get("max_labels")
    spec = RunSpec(task=task_name, algo=algo, labeler="expert", budget=budget, seed=seed, mode="full")
    env = task.make_env(seed, True)
    cls, policy, kwargs = model_arguments(spec, env.action_space)
    model: Any = cls(policy, env, **kwargs)
    if log_folder is not None:
        model.set_logger(configure(str(log_folder), ["csv"]))
    seconds: dict[str, float] = defaultdict(float)
    cpu_seconds: dict[str, float] = defaultdict(float)
    timed(model, PHASES if hasattr(model, "finetune_phase") else ("train",), seconds, cpu_seconds)
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(task.timesteps["full"])
    total, cpu_total = time.perf_counter() - start, time.process_time() - cpu_start
    finetune = getattr(model, "n_finetune_updates", 0)
    return {
        "algo": algo,
        "features_extractor": type(model.policy.features_extractor).__name__
        if hasattr(model.policy, "features_extractor")
        else type(model.q_net.features_extractor).__name__,
        "env_steps": model.num_timesteps,
        "gradient_steps": model._n_updates + finetune,
        "finetune_gradient_steps": finetune,
        "finetune_share_of_gradient_steps": round(finetune / max(model._n_updates + finetune, 1), 3),
        "labels": len(model.labeled_buffer) if hasattr(model, "labeled_buffer") else 0,
        "total_seconds": round(total, 2),
        "phase_seconds": {"collection": round(total - sum(seconds.values()), 2)}
        | {name: round(value, 2) for name, value in seconds.items()},
        "phase_shares": {"collection": round(1 - sum(seconds.values()) / total, 3)}
        | {name: round(value / total, 3) for name, value in seconds.items()},
        "seconds_per_env_step": total / model.num_timesteps,
        # CPU time of the process: what the run costs, whatever else the machine runs meanwhile.
        "cpu_seconds_per_env_step": cpu_total / model.num_timesteps,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def whole_run_report(task: str, algos: list[str], seed: int, logs: pathlib.Path | None = None) -> dict[str, Any]:
    """:func:`measure_whole_run` of each of ``algos``, each in a fresh process, and the ratios to the first; each
    run's CSV log in ``logs/<task>_<algo>/`` when ``logs`` is given."""
    runs = []
    for algo in algos:
        folder = None if logs is None else logs / f"{task}_{algo}"
        with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
            runs.append(pool.submit(measure_whole_run, algo, task, seed, folder).result())
    first = runs[0]
    return {
        "task": task,
        "commit": commit_hash(),
        "machine": f"{platform.processor() or platform.machine()}, 1 torch thread",
        "whole_run": True,
        "runs": runs,
        f"ratio_over_{first['algo']}": {
            run["algo"]: {
                key: round(run[key] / first[key], 2)
                for key in ("seconds_per_env_step", "cpu_seconds_per_env_step", "peak_rss_mb")
            }
            for run in runs[1:]
        },
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--task", choices=[name for name, task in TASKS.items() if not task.continuous], default="cartpole-zero"
    )
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--gradient-steps", type=int, default=200, help="propagation gradient steps per iteration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--sb3-encoder",
        action="store_true",
        help="use SB3's default features extractor (NatureCNN for images), not the task's",
    )
    parser.add_argument("--replay-buffer", choices=REPLAY_BUFFERS, default="sb3", help="the replay buffer of both")
    parser.add_argument(
        "--compare-buffers", action="store_true", help="ICoPro with SB3's buffer, then with the frame buffer (no DQN)"
    )
    parser.add_argument("--repeats", type=int, default=1, help="with --compare-buffers: pairs of runs, alternating")
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="torch threads of each run (1: CPU times free of threads spinning)"
    )
    parser.add_argument("--whole-run", action="store_true", help="each of --algos for the task's whole run (see above)")
    parser.add_argument("--algos", nargs="+", choices=sorted(ALGORITHMS), default=["dqn", "icopro"])
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    if args.whole_run:
        logs = None if args.out is None else log_folder(args.out)
        write_report(whole_run_report(args.task, args.algos, args.seed, logs), args.out)
        return
    runs = (
        [("icopro", "sb3"), ("icopro", "frames")] * args.repeats
        if args.compare_buffers
        else [("dqn", args.replay_buffer), ("icopro", args.replay_buffer)]
    )
    results: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for algo, buffer in runs:
        with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
            results[algo, buffer].append(
                pool.submit(
                    measure,
                    algo,
                    args.task,
                    args.iterations,
                    args.gradient_steps,
                    args.seed,
                    not args.sb3_encoder,
                    buffer,
                    args.torch_threads,
                ).result()
            )
    report: dict[str, Any] = {
        "task": args.task,
        "commit": commit_hash(),
        "machine": f"{platform.processor() or platform.machine()}, {args.torch_threads or th.get_num_threads()} torch threads",
        "iterations": args.iterations,
    }
    if args.compare_buffers:
        sb3, frames = results["icopro", "sb3"], results["icopro", "frames"]
        report.update(
            icopro_sb3_buffer=sb3,
            icopro_frame_buffer=frames,
            # Of the medians over the repeats (the machine's load moves single runs).
            ratio_frame_buffer_over_sb3_buffer={
                key: round(statistics.median(r[key] for r in frames) / statistics.median(r[key] for r in sb3), 3)
                for key in RATIO_KEYS
            },
            same_parameters=len({r["parameters_sha256"] for r in sb3 + frames}) == 1,
        )
    else:
        (dqn,), (icopro,) = results["dqn", args.replay_buffer], results["icopro", args.replay_buffer]
        report.update(
            replay_buffer=args.replay_buffer,
            dqn=dqn,
            icopro=icopro,
            ratio_icopro_over_dqn={key: round(icopro[key] / dqn[key], 2) for key in RATIO_KEYS[:2]},
        )
    write_report(report, args.out)


if __name__ == "__main__":
    main()
