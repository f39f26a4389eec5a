"""How well can the task's network imitate the expert at all? Behaviour cloning on the expert's own states.

    python benchmarks/studies/bc_ceiling.py --task highway-fast-20k --labels 1000 3000 10000 \
        --out benchmarks/studies/results/bc_ceiling.json

ICoPro's labels lie on the agent's states, a few per segment. This measures the ceiling that leaves out: the expert
drives the task's training env for ``max(--labels)`` steps, and a fresh copy of the task's ICoPro network (same
seed, same settings) is fitted by ICoPro's own finetune phase (large-margin loss, the task's learning rate, epochs
and target accuracy) to the first N of those states, each labelled with the expert's action. Each fitted network's
greedy policy is then scored on the benchmark's evaluation episodes (:func:`~sb3_icopro.callbacks.evaluate_actor`,
the same seeds as a run's), beside the expert's own score on them. If the network cannot reach the expert's return
from many labels on the expert's own states, the gap to the expert is the network's (or the observation's), not the
corrections'.

On a continuous task (``--task highway-continuous``, ``pendulum-spin``) the network is ICoProSAC's, fitted by its
finetune phase (the actor's label loss; the critics have no rejected action to rank the label above), and a label
counts as fitted when the deterministic action lies within the model's ``label_tolerance``; the reports also give
the mean distance (``action_distance``, a share of the action range) to the expert's action.

``--observations standardized`` fits and scores the same network on observations standardised as SB3's
``VecNormalize`` does (``clip((obs - mean) / sqrt(var + 1e-8), -10, 10)``), with the mean and variance of the fitted
states, frozen: does the scale of the inputs limit what the network learns from few labels?
``--variant NAME '{"key": value}'`` fits once more with ICoPro's arguments changed (e.g. the finetune target, the
network's ``policy_kwargs``). Every fit reports its accuracy per action on its own labels and on 2,000 held-out
states of the expert (those after the fitted ones), beside its true return, how its evaluation episodes ended
(crashes and leaving the road, where the env says), and its distance to the expert's action on the states its own
policy meets (with the highway expert: how its steering depends on the lateral offset and heading there).

Where the labels lie: ``--action-noise STD`` collects the expert's states with Gaussian noise on its actions (DART;
Box actions); ``--dagger-rounds K`` spends K parts of each fit's labels on states of its own policy, labelled by
the expert and fitted in rounds (DAgger), the labelling that ICoPro's corrections approximate.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from typing import Any

import numpy as np
import torch as th

from sb3_icopro.benchmark.reports import commit_hash, write_report
from sb3_icopro.benchmark.run import model_arguments
from sb3_icopro.benchmark.spec import RunSpec
from sb3_icopro.benchmark.tasks import TASKS
from sb3_icopro.callbacks import evaluate_actor


def expert_states(
    task_name: str, seed: int, n: int, expert_settings: dict[str, Any] | None = None, action_noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """``n`` states of the expert (its spec's arguments overridden by ``expert_settings``) driving the task's training
    env, its action in each (integers, or vectors for a continuous task), and its mean true return.

    :param action_noise: for Box actions, the standard deviation (in the box's units) of Gaussian noise added to the
        expert's action before it is taken, clipped to the box; the label stays the expert's action (DART, Laskey et
        al. 2017): the states then include the expert's recoveries from small errors
    """
    task = TASKS[task_name]
    if action_noise < 0 or (action_noise > 0 and not task.continuous):
        raise ValueError(f"action_noise must be >= 0 and needs a Box action space, got {action_noise} on {task_name}")
    venv = task.make_env(seed, True)
    expert = task.make_expert("policy", **(expert_settings or {}))
    rng = np.random.default_rng(seed)
    space: Any = venv.action_space

    def noisy_expert(obs: Any, info: dict[str, Any], label: Any) -> Any:
        if action_noise == 0:
            return label
        return np.clip(label + rng.normal(0.0, action_noise, label.shape), space.low, space.high).astype(label.dtype)

    observations, actions, returns, _ = labelled_rollout(task, expert, venv, noisy_expert, n)
    venv.close()
    return observations, actions, float(np.mean(returns)) if returns else float("nan")


def labelled_rollout(
    task: Any, expert: Any, venv: Any, act: Any, n: int, start: tuple[Any, dict[str, Any]] | None = None
) -> tuple[np.ndarray, np.ndarray, list[float], tuple[Any, dict[str, Any]]]:
    """``n`` steps of ``act(obs, info, label)`` driving ``venv`` (one env) from ``start`` (an observation and its
    info; a reset if ``None``), where ``label`` is the expert's action in the state: the states, the expert's actions
    in them, the true returns of the episodes that ended, and the observation and info reached."""
    from sb3_icopro.envs import TRUE_REWARD_KEY

    obs, info = start if start is not None else (venv.reset(), venv.unwrapped.reset_infos[0])
    observations: list[np.ndarray] = []
    labels: list[Any] = []
    returns: list[float] = []
    episode_return = 0.0
    while len(labels) < n:
        label = expert_action(task, expert, obs[0], info)
        observations.append(obs[0].copy())
        labels.append(label)
        obs, _, dones, infos = venv.step(np.array([act(obs, info, label)]))
        episode_return += float(infos[0][TRUE_REWARD_KEY])
        info = venv.unwrapped.reset_infos[0] if dones[0] else infos[0]
        if dones[0]:
            returns.append(episode_return)
            episode_return = 0.0
    dtype = np.float32 if task.continuous else np.int64
    return np.stack(observations), np.array(labels, dtype=dtype), returns, (obs, info)


def expert_action(task: Any, expert: Any, observation: np.ndarray, info: dict[str, Any]) -> Any:
    """The expert's action: an integer, or a float32 vector on a continuous task."""
    action = expert.act(observation, info)
    return np.asarray(action, dtype=np.float32) if task.continuous else int(action)


OBSERVATION_SCALES = ("raw", "standardized")


def standardizer(observations: np.ndarray, scale: str) -> Any:
    """The map applied to observations before the network sees them: identity (``raw``), or ``VecNormalize``'s
    standardisation with the mean and variance of ``observations`` (``standardized``)."""
    if scale == "raw":
        return lambda obs: obs
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    stats = RunningMeanStd(shape=observations.shape[1:])
    stats.update(observations.astype(np.float64))
    return lambda obs: np.clip((obs - stats.mean) / np.sqrt(stats.var + 1e-8), -10.0, 10.0).astype(np.float32)


def expert_action_summary(actions: np.ndarray) -> dict[str, Any]:
    """How often the expert took each action, or, for Box actions, their mean and standard deviation."""
    if actions.dtype.kind == "f":
        return {
            "expert_action_mean": actions.astype(np.float64).mean(axis=0).round(4).tolist(),
            "expert_action_std": actions.astype(np.float64).std(axis=0).round(4).tolist(),
        }
    return {"expert_action_counts": np.bincount(actions, minlength=int(actions.max()) + 1).tolist()}


def episode_end_summary(ends: list[dict[str, Any]]) -> dict[str, Any]:
    """How the evaluation episodes ended (:func:`run.evaluate`'s ``episode_ends``): their mean length and, where the
    env reports them (highway-env's ``crashed`` and ``rewards["on_road_reward"]``), how many ended in a crash and how
    many off the road."""
    summary: dict[str, Any] = {"episode_length": round(float(np.mean([end["length"] for end in ends])), 2)}
    infos = [end["info"] for end in ends]
    if any("crashed" in info for info in infos):
        summary["episodes_crashed"] = sum(bool(info.get("crashed", False)) for info in infos)
    if any("on_road_reward" in info.get("rewards", {}) for info in infos):
        summary["episodes_off_road"] = sum(info.get("rewards", {}).get("on_road_reward", 1.0) == 0 for info in infos)
    return summary


HELD_OUT = 2000
"""Expert states after the fitted ones, on which every fit's accuracy is measured (``--held-out``)."""


def accuracy_by_action(predicted: np.ndarray, actions: np.ndarray, model: Any = None) -> dict[str, Any]:
    """The share of ``actions`` that ``predicted`` gets right, in all (``all``) and per expert action; for Box
    actions, the share within the model's ``label_tolerance`` (as its finetune phase counts a fitted label), and
    the mean distance (:func:`~sb3_icopro.common.losses.action_distance`) in ``mean_distance`` and each dimension's
    in ``mean_distance_per_dimension`` (half the absolute difference of the scaled actions)."""
    if actions.dtype.kind == "f":
        from sb3_icopro.common.losses import action_distance

        predicted_scaled, actions_scaled = (th.as_tensor(model.policy.scale_action(a)) for a in (predicted, actions))
        distances = action_distance(predicted_scaled, actions_scaled).numpy()
        per_dimension = 0.5 * (predicted_scaled - actions_scaled).abs().flatten(1).mean(dim=0)
        return {
            "all": round(float(np.mean(distances <= model.label_tolerance)), 4),
            "mean_distance": round(float(distances.mean()), 4),
            "mean_distance_per_dimension": [round(float(d), 4) for d in per_dimension],
        }
    shares = {"all": round(float(np.mean(predicted == actions)), 4)}
    for action in np.unique(actions):
        shares[str(int(action))] = round(float(np.mean(predicted[actions == action] == action)), 4)
    return shares


def with_expert_dimensions(act: Any, task: Any, dimensions: list[int], expert_settings: dict[str, Any]) -> Any:
    """``act(obs, info)`` with its Box action's ``dimensions`` replaced by the task's expert's."""
    expert = task.make_expert("policy", **expert_settings)

    def mixed(obs: Any, info: dict[str, Any]) -> np.ndarray:
        action = np.array(act(obs, info), dtype=np.float32)
        action[dimensions] = expert_action(task, expert, obs[0], info)[dimensions]
        return action

    return mixed


class ClosedLoop:
    """A fit's policy ``act(obs, info)`` that also records, in each state it meets, the expert's action there: how far
    the fit is from the expert on its own states, where its errors have taken it (``own_states_accuracy``).

    With :class:`~sb3_icopro.experts.HighwayContinuousExpert`, ``own_states_steering_law`` also gives the
    least-squares fit of the fit's and of the expert's steering (scaled to [-1, 1]) on the car's lateral offset from
    the expert's target lane (m) and its heading (rad) over those states: whether the fit steers back as the expert
    does.
    """

    def __init__(self, task: Any, expert: Any, act: Any) -> None:
        self.task, self.expert, self.act = task, expert, act
        self.actions: list[Any] = []
        self.labels: list[Any] = []
        self.steering_inputs: list[tuple[float, float]] = []

    def __call__(self, obs: Any, info: dict[str, Any]) -> Any:
        action = self.act(obs, info)
        self.actions.append(action)
        self.labels.append(expert_action(self.task, self.expert, obs[0], info))
        if hasattr(self.expert, "steering_inputs"):
            self.steering_inputs.append(self.expert.steering_inputs(obs[0], info))
        return action

    def summary(self, model: Any) -> dict[str, Any]:
        """``own_states_accuracy`` as :func:`accuracy_by_action` counts it, and the steering law where known."""
        actions, labels = np.asarray(self.actions), np.asarray(self.labels)
        summary: dict[str, Any] = {"own_states_accuracy": accuracy_by_action(actions, labels, model)}
        if self.steering_inputs:
            inputs = np.column_stack([np.asarray(self.steering_inputs), np.ones(len(labels))])
            law = {}
            for name, values in (("fit", actions), ("expert", labels)):
                steering = np.asarray(model.policy.scale_action(values))[:, 1]
                coefficients, *_ = np.linalg.lstsq(inputs, steering, rcond=None)
                residual = steering - inputs @ coefficients
                r2 = 1.0 - float(residual.var() / steering.var()) if steering.var() > 0 else float("nan")
                law[name] = {
                    "offset": round(float(coefficients[0]), 4),
                    "heading": round(float(coefficients[1]), 4),
                    "r2": round(r2, 3),
                }
            summary["own_states_steering_law"] = law
        return summary


def fit_and_score(
    task_name: str,
    seed: int,
    observations: np.ndarray,
    actions: np.ndarray,
    n_episodes: int,
    scale: str = "raw",
    overrides: dict[str, Any] | None = None,
    held_out: tuple[np.ndarray, np.ndarray] | None = None,
    expert_dimensions: tuple[tuple[int, ...], ...] = (),
    expert_settings: dict[str, Any] | None = None,
    dagger_rounds: int = 0,
) -> dict[str, Any]:
    """A fresh ICoPro network of the task fitted to the labels by the finetune phase, scored on the true return.

    :param expert_dimensions: for Box actions, sets of action dimensions to score again with the expert's own
        action in them and the fit's in the others (``true_return_expert_<dims>``): which dimension's cloning error
        costs the return
    :param expert_settings: the arguments of the expert's spec that were overridden (``--expert-settings``)
    :param dagger_rounds: DAgger (Ross et al. 2011) with as many labels in all: the first of ``observations`` are
        fitted, then each of ``dagger_rounds`` rounds adds as many states of the fit's own deterministic policy
        driving the training env (seed + 1), each labelled with the expert's action, and fits again (the finetune
        phase goes on from the last fit, as ICoPro's does); the labels are split in equal parts, the first the
        largest
    """
    from stable_baselines3.common.logger import Logger

    task = TASKS[task_name]
    env = task.make_env(seed, True)
    algo = "icopro-sac" if task.continuous else "icopro"
    n_labels = len(actions)
    if not 0 <= dagger_rounds < n_labels:
        raise ValueError(f"dagger_rounds must be in [0, {n_labels}), got {dagger_rounds}")
    cls, policy, kwargs = model_arguments(RunSpec(task_name, algo, "expert", n_labels, seed, "full"), env.action_space)
    kwargs.update(labeler=None, queries_per_iteration=0, labeled_buffer_size=max(n_labels, 1), **(overrides or {}))
    model = cls(policy, env, **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))  # the finetune phase's figures, read below
    per_round = n_labels // (dagger_rounds + 1)
    observations, actions = (
        observations[: n_labels - dagger_rounds * per_round],
        actions[: n_labels - dagger_rounds * per_round],
    )
    transform = standardizer(observations, scale)

    def greedy(obs: Any, info: dict[str, Any]) -> Any:
        action = model.predict(transform(obs), deterministic=True)[0][0]
        return action if task.continuous else int(action)

    def predicted(states: np.ndarray) -> np.ndarray:
        return np.asarray(model.predict(transform(states), deterministic=True)[0])

    expert = task.make_expert("policy", **(expert_settings or {}))
    rollout_env = task.make_env(seed + 1, True) if dagger_rounds else None
    states, labels, reached, fit_returns = observations, actions, None, []  # the first fit's: the expert's states
    start = time.perf_counter()
    for round_ in range(dagger_rounds + 1):
        if round_ > 0:  # DAgger: the states the last fit's own policy meets, labelled by the expert
            states, labels, returns, reached = labelled_rollout(
                task, expert, rollout_env, lambda obs, info, label: greedy(obs, info), per_round, reached
            )
            fit_returns.append(round(float(np.mean(returns)), 3) if returns else None)
            observations, actions = np.concatenate([observations, states]), np.concatenate([actions, labels])
        model.labeled_buffer.add(transform(states), labels, is_correction=np.ones(len(labels), dtype=bool))
        model.finetune_phase()
    fit_seconds = time.perf_counter() - start
    values = model.logger.name_to_value
    eval_env = task.make_env(seed + 10_000, False)

    accuracies: dict[str, Any] = {"train_accuracy": accuracy_by_action(predicted(observations), actions, model)}
    if dagger_rounds:
        accuracies["dagger_rollout_returns"] = fit_returns
    if held_out is not None:
        held_out_predicted = predicted(held_out[0])
        accuracies["held_out_accuracy"] = accuracy_by_action(held_out_predicted, held_out[1], model)
        expert_values = None if task.continuous else task.make_expert("labeler").predict_values(held_out[0])
        if expert_values is not None:
            # The expert's own values say how bad a disagreement is: a gap over half its crash penalty is a
            # predicted crash, where most other disagreements are near ties (IDLE or FASTER on a free road).
            gap = expert_values.max(axis=1) - expert_values[np.arange(len(expert_values)), held_out_predicted]
            penalty = float(getattr(task.make_expert("labeler"), "crash_penalty", 10.0))
            accuracies["held_out_value_gap"] = round(float(gap.mean()), 4)
            accuracies["held_out_crash_choices"] = round(float(np.mean(gap > penalty / 2)), 4)
    ends: list[dict[str, Any]] = []
    own_states = ClosedLoop(task, expert, greedy)
    evaluation = evaluate_actor(own_states, eval_env, n_episodes, ends)
    true_return, true_std = evaluation.mean_true_reward, evaluation.std_true_reward
    mixed: dict[str, float] = {}
    for dimensions in expert_dimensions:
        policy = with_expert_dimensions(greedy, task, list(dimensions), expert_settings or {})
        key = "true_return_expert_" + "_".join(str(d) for d in dimensions)
        mixed[key] = round(evaluate_actor(policy, task.make_env(seed + 10_000, False), n_episodes).mean_true_reward, 3)
    return {
        "labels": n_labels,
        "dagger_rounds": dagger_rounds,
        "observations": scale,
        **accuracies,
        "finetune_accuracy": round(float(values["train/finetune_accuracy"]), 4),
        "finetune_epochs": int(values["train/finetune_epochs"]),
        "fit_seconds": round(fit_seconds, 1),
        "true_return": round(true_return, 3),
        "true_return_std": round(true_std, 3),
        **episode_end_summary(ends),
        **own_states.summary(model),
        **mixed,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="highway-fast-20k", choices=sorted(TASKS))
    parser.add_argument("--labels", type=int, nargs="+", default=[1000, 3000, 10000], help="label counts to fit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=None, help="evaluation episodes (default: the task's, full mode)")
    parser.add_argument(
        "--observations", nargs="+", default=["raw"], choices=OBSERVATION_SCALES, help="input scales to fit with"
    )
    parser.add_argument(
        "--variant", nargs=2, action="append", default=[], metavar=("NAME", "JSON"), help="ICoPro arguments to change"
    )
    parser.add_argument("--no-default", action="store_true", help="fit only the --variant settings")
    parser.add_argument("--held-out", type=int, default=HELD_OUT, help="expert states to measure accuracy on")
    parser.add_argument(
        "--expert-dimensions",
        nargs="+",
        default=[],
        metavar="DIMS",
        help="Box actions: also score each fit with the expert's action in these dimensions (e.g. 0 1 0,1)",
    )
    parser.add_argument(
        "--expert-settings",
        type=json.loads,
        default={},
        metavar="JSON",
        help="arguments of the task's expert spec to override, e.g. a continuous expert's gains",
    )
    parser.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        metavar="STD",
        help="Box actions: collect the expert's states with Gaussian noise of this std added to its actions (DART)",
    )
    parser.add_argument(
        "--dagger-rounds",
        type=int,
        default=0,
        metavar="K",
        help="DAgger: each fit's labels in K + 1 parts, the first on the expert's states, each other on the fit's own",
    )
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)
    expert_dimensions = tuple(tuple(int(d) for d in text.split(",")) for text in args.expert_dimensions)
    th.set_num_threads(1)
    task = TASKS[args.task]
    n_episodes = args.episodes or task.eval_episodes["full"]
    observations, actions, expert_return = expert_states(
        args.task, args.seed, max(args.labels) + args.held_out, args.expert_settings, args.action_noise
    )
    held_out = observations[max(args.labels) :], actions[max(args.labels) :]
    observations, actions = observations[: max(args.labels)], actions[: max(args.labels)]

    def expert_act(obs: Any, info: dict[str, Any]) -> Any:
        return expert_action(task, expert, obs[0], info)

    expert = task.make_expert("policy", **args.expert_settings)
    expert_ends: list[dict[str, Any]] = []
    expert_evaluation = evaluate_actor(expert_act, task.make_env(args.seed + 10_000, False), n_episodes, expert_ends)
    expert_eval, expert_std = expert_evaluation.mean_true_reward, expert_evaluation.std_true_reward
    report: dict[str, Any] = {
        "task": args.task,
        "seed": args.seed,
        "commit": commit_hash(),
        "evaluation_episodes": n_episodes,
        "expert_settings": args.expert_settings,
        "action_noise": args.action_noise,
        "expert_true_return": round(expert_eval, 3),
        "expert_true_return_std": round(expert_std, 3),
        "expert_episodes": episode_end_summary(expert_ends),
        "expert_return_while_collecting": round(expert_return, 3),
        **expert_action_summary(actions),
        "fits": [],
    }
    from sb3_icopro.zoo.specs import build_from_spec

    variants: list[tuple[str, dict[str, Any]]] = [("default", {})] if not args.no_default else []
    variants += [(name, json.loads(text)) for name, text in args.variant]
    for name, given in variants:
        overrides = {key: build_from_spec(value) for key, value in given.items()}  # specs (classes) built
        for scale in args.observations:
            for n in sorted(args.labels):
                fit = fit_and_score(
                    args.task,
                    args.seed,
                    observations[:n],
                    actions[:n],
                    n_episodes,
                    scale,
                    overrides,
                    held_out,
                    expert_dimensions,
                    args.expert_settings,
                    args.dagger_rounds,
                )
                fit = {"variant": name, "overrides": given, **fit}
                print(fit, flush=True)
                report["fits"].append(fit)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
