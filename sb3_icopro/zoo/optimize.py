"""rl-zoo3's hyperparameter search (``-optimize``) for ICoPro, PVP, RLIF and DQfD, scored on the true return.

The samplers follow rl-zoo3's own (``rl_zoo3.hyperparams_opt``): ``sample_<algo>_params(trial, n_actions, n_envs,
additional_args)`` suggests values, which become the trial's ``params``, and returns them converted to model
arguments by :func:`convert_corrective_params`, the converter rl-zoo3 applies to a stored trial's ``params`` when
training with ``--storage ... --study-name ... --trial-id N``. Sampled values replace the config's; the others
(buffers, labeler, n-step, ...) come from the config and ``-params``.

What each sampler searches (ranges below):

- every algorithm: ``steps_per_iteration`` (iteration length), ``queries_per_iteration``, ``segment_length``,
  ``learning_rate`` (the TD / propagation phase) and the network size (``policy_kwargs: net_arch``);
- ICoPro: also ``margin``, ``label_weight``, ``pseudo_label_weight`` and ``finetune_learning_rate``;
- DQfD: also ``margin`` and ``label_weight`` (it has neither finetune phase nor pseudo-labels);
- PVP: also ``proxy_value_weight``, the weight of its label term;
- RLIF: nothing more (its only other parameter, the intervention penalty, scales every Q-value alike).

The objective is rl-zoo3's, with :class:`TrueRewardTrialEvalCallback`: a trial's value is the mean true return of
its last evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import optuna
import rl_zoo3.hyperparams_opt
from rl_zoo3.callbacks import TrialEvalCallback

from sb3_icopro.callbacks import TrueRewardEvalCallback

STEPS_PER_ITERATION = [256, 512, 1024, 2048]
"""Iteration lengths searched, in env steps (powers of two, so any power-of-two ``n_envs`` divides them)."""
SEGMENT_LENGTHS = [5, 10, 25]
"""Segment lengths searched (the reference: 10 on highway, 25 on Atari)."""
QUERIES_PER_ITERATION = (1, 40)
"""Range of segments queried per iteration (log scale; the reference: 10 on highway, 20 on Atari)."""
NET_ARCH = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}
"""Network sizes searched: hidden layers of the Q-network (the shared trunk of a dueling one); rl-zoo3's names."""

Sampler = Callable[[optuna.Trial, int, int, dict], dict[str, Any]]


def convert_corrective_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Model arguments from a trial's ``params``: ``net_arch`` (a name of :data:`NET_ARCH`) becomes
    ``policy_kwargs``; the other values are arguments as they are."""
    hyperparams = dict(sampled_params)
    if "net_arch" in hyperparams:
        hyperparams["policy_kwargs"] = {"net_arch": NET_ARCH[hyperparams.pop("net_arch")]}
    return hyperparams


def _sample_iterations(trial: optuna.Trial, n_envs: int) -> dict[str, Any]:
    """What every corrective algorithm searches: the iteration schedule, the TD learning rate, the network size."""
    steps: int = trial.suggest_categorical("steps_per_iteration", STEPS_PER_ITERATION)
    segment: int = trial.suggest_categorical("segment_length", SEGMENT_LENGTHS)
    params = {
        "steps_per_iteration": steps,
        "segment_length": segment,
        "queries_per_iteration": trial.suggest_int("queries_per_iteration", *QUERIES_PER_ITERATION, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCH)),
    }
    if steps % n_envs != 0 or segment > steps // n_envs:
        # Pruned rather than failed: a ValueError from the model's constructor would end the whole study.
        raise optuna.TrialPruned(
            f"steps_per_iteration={steps} with n_envs={n_envs} does not give whole iterations of at least "
            f"segment_length={segment} steps per env"
        )
    return params


def _sample_margin_loss(trial: optuna.Trial) -> dict[str, Any]:
    return {
        "margin": trial.suggest_float("margin", 0.05, 2.0, log=True),
        "label_weight": trial.suggest_float("label_weight", 0.05, 5.0, log=True),
    }


def sample_icopro_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """ICoPro's search space: the iterations, the margin loss and its weights, both learning rates, the network."""
    params = {**_sample_iterations(trial, n_envs), **_sample_margin_loss(trial)}
    params["pseudo_label_weight"] = trial.suggest_float("pseudo_label_weight", 0.05, 5.0, log=True)
    params["finetune_learning_rate"] = trial.suggest_float("finetune_learning_rate", 1e-5, 3e-3, log=True)
    return convert_corrective_params(params)


def sample_dqfd_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """DQfD's search space: the iterations, the margin loss and its weight, the learning rate, the network."""
    return convert_corrective_params({**_sample_iterations(trial, n_envs), **_sample_margin_loss(trial)})


def sample_pvp_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """PVP's search space: the iterations, the weight of the proxy-value term, the learning rate, the network."""
    params = _sample_iterations(trial, n_envs)
    params["proxy_value_weight"] = trial.suggest_float("proxy_value_weight", 0.1, 10.0, log=True)
    return convert_corrective_params(params)


def sample_rlif_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """RLIF's search space: the iterations, the learning rate, the network."""
    return convert_corrective_params(_sample_iterations(trial, n_envs))


SAMPLERS: dict[str, Sampler] = {
    "icopro": sample_icopro_params,
    "pvp": sample_pvp_params,
    "rlif": sample_rlif_params,
    "dqfd": sample_dqfd_params,
}
"""``--algo`` name -> sampler, added to rl-zoo3's ``HYPERPARAMS_SAMPLER`` by :func:`register_samplers`."""


def register_samplers() -> None:
    """Add :data:`SAMPLERS` to rl-zoo3's ``HYPERPARAMS_SAMPLER``, and :func:`convert_corrective_params` for each to
    its ``HYPERPARAMS_CONVERTER`` (the dicts every rl-zoo3 module imports, updated in place)."""
    rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER.update(SAMPLERS)
    rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER.update(dict.fromkeys(SAMPLERS, convert_corrective_params))


def labels_a_run_can_query(hyperparams: Mapping[str, Any], n_timesteps: int) -> int:
    """The most labels a run of ``n_timesteps`` env steps adds: every iteration's queries answered "all good".

    :param hyperparams: model arguments with ``steps_per_iteration``, ``queries_per_iteration`` and
        ``segment_length`` (and optionally ``max_labels``, the budget, which the last batch may overshoot)
    :param n_timesteps: env steps of the run
    """
    per_iteration = hyperparams["queries_per_iteration"] * hyperparams["segment_length"]
    labels = math.ceil(n_timesteps / hyperparams["steps_per_iteration"]) * per_iteration
    if hyperparams.get("max_labels") is not None:
        labels = min(labels, hyperparams["max_labels"] + per_iteration)
    return labels


def fitted_to_run(sampler: Sampler, hyperparams: Mapping[str, Any], n_timesteps: int) -> Sampler:
    """``sampler``, its values fitted to the run they are tried on.

    rl-zoo3 updates the config's arguments with the sampled ones: ``policy_kwargs`` would replace the config's
    whole (e.g. a features extractor), and the config's ``labeled_buffer_size``, sized for its own iterations, may be
    too small for sampled ones (a full labeled buffer stops training). The returned sampler keeps the config's other
    ``policy_kwargs`` and raises ``labeled_buffer_size`` to :func:`labels_a_run_can_query`.

    :param sampler: a sampler of :data:`SAMPLERS`
    :param hyperparams: the model arguments from the config, before sampling
    :param n_timesteps: env steps of each trial
    """

    def sample(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
        sampled = sampler(trial, n_actions, n_envs, additional_args)
        if "policy_kwargs" in sampled:
            sampled["policy_kwargs"] = {**(hyperparams.get("policy_kwargs") or {}), **sampled["policy_kwargs"]}
        merged = {**hyperparams, **sampled}
        if all(key in merged for key in ("steps_per_iteration", "queries_per_iteration", "segment_length")):
            needed = labels_a_run_can_query(merged, n_timesteps)
            sampled["labeled_buffer_size"] = max(int(merged.get("labeled_buffer_size", 1)), needed, 1)
        return sampled

    return sample


class TrueRewardTrialEvalCallback(TrialEvalCallback, TrueRewardEvalCallback):
    """rl-zoo3's ``TrialEvalCallback`` on :class:`~sb3_icopro.callbacks.TrueRewardEvalCallback`: each evaluation
    reports its mean true return to optuna (for pruning, and as the trial's value), and the mean proxy return goes
    to the trial's user attribute ``mean_proxy_reward`` (a column of rl-zoo3's report CSV).

    Takes ``TrialEvalCallback``'s arguments.
    """

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        keep_training = super()._on_step()
        if evaluating and not math.isnan(self.last_mean_proxy_reward):
            self.trial.set_user_attr("mean_proxy_reward", self.last_mean_proxy_reward)
        return keep_training
