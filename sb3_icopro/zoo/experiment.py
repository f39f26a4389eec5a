"""rl-zoo3's ExperimentManager, taught what ICoPro's configs need; everything else is rl-zoo3's own.

What it adds:

- hyperparameters given as specs (``{class: ..., kwargs: ...}``, see :mod:`sb3_icopro.zoo.specs`) are built
  before they reach the algorithm, and so are specs among a ``callback:`` entry's keyword arguments (e.g.
  ``sb3_icopro.labelers.LabelerCallback: {labeler: {class: ...}}``); the saved ``config.yml`` keeps the specs;
- an ``eval_env_wrapper`` key (same format as ``env_wrapper``) wraps the evaluation envs instead of
  ``env_wrapper`` (for Atari: no life loss as terminal in evaluation, as in the reference);
- every env is monitored by :class:`~sb3_icopro.envs.TrueRewardMonitor`, so what rl-zoo3 reads as the episode
  reward is the true return: ``monitor.csv`` (``plot_train``), ``evaluations.npz`` (``all_plots``),
  ``best_model.zip`` and the ``-optimize`` objective; the proxy return is recorded beside it (``proxy_r``,
  ``proxy_results``, ``eval/mean_proxy_reward``, ``rollout/ep_proxy_rew_mean``);
- evaluations use :class:`~sb3_icopro.callbacks.TrueRewardEvalCallback`, which checks that they count the true
  return, and ``-optimize`` trials :class:`~sb3_icopro.zoo.optimize.TrueRewardTrialEvalCallback`; training logs
  ``rollout/ep_true_rew_mean`` (:class:`~sb3_icopro.callbacks.TrueRewardLoggerCallback`);
- ``-optimize`` samples with :mod:`sb3_icopro.zoo.optimize`'s samplers for these algorithms, fitted to the run
  (labeled buffer size, the config's other ``policy_kwargs``);
- before training, :func:`run_plan`'s line says how many whole iterations the run takes; with
  ``evaluate_short_runs``, a run shorter than the evaluation interval is evaluated once, at its end; a run that
  queries without a labeler stops at set-up with :class:`MissingLabelerError`;
- without ``-conf``, an algorithm of :data:`~sb3_icopro.zoo.algos.ALGOS` reads ``<algo>.yml`` of the package's
  zoo configs (:data:`sb3_icopro.configs.CONFIG_DIR`: the repository's ``zoo_configs/``, packaged in the wheel).
"""

from __future__ import annotations

import contextlib
import math
from collections import OrderedDict
from collections.abc import Callable, Iterator, MutableMapping
from typing import Any

import rl_zoo3.exp_manager
import rl_zoo3.utils
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER
from rl_zoo3.utils import get_wrapper_class
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_icopro.callbacks import TrueRewardEvalCallback, TrueRewardLoggerCallback
from sb3_icopro.configs import CONFIG_DIR as CONFIG_DIR  # re-exported: the folder the defaults come from
from sb3_icopro.configs import config_path
from sb3_icopro.envs.monitor import true_reward_monitors
from sb3_icopro.labelers import LabelerCallback
from sb3_icopro.zoo.algos import ALGOS, register_algos
from sb3_icopro.zoo.optimize import SAMPLERS, TrueRewardTrialEvalCallback, fitted_to_run
from sb3_icopro.zoo.specs import build_from_spec

EVAL_ENV_WRAPPER_KEY = "eval_env_wrapper"


class MissingLabelerError(ValueError):
    """A run that queries labels was configured without a labeler (``sb3_icopro.train`` prints it on one line)."""


@contextlib.contextmanager
def replaced(owner: Any, name: str, value: Any) -> Iterator[None]:
    """Temporarily set ``owner.name = value``."""
    previous = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, previous)


@contextlib.contextmanager
def replaced_item(mapping: MutableMapping[Any, Any], key: Any, value: Any) -> Iterator[None]:
    """Temporarily set ``mapping[key] = value``."""
    previous = mapping[key]
    mapping[key] = value
    try:
        yield
    finally:
        mapping[key] = previous


def build_callback_specs(callbacks: Any) -> Any:
    """rl-zoo3's ``callback:`` value with the specs among each callback's keyword arguments built."""
    entries = callbacks if isinstance(callbacks, list) else [callbacks]
    built = []
    for entry in entries:
        if isinstance(entry, dict) and len(entry) == 1:
            name, kwargs = next(iter(entry.items()))
            entry = {name: build_from_spec(kwargs or {})}
        built.append(entry)
    return built if isinstance(callbacks, list) else built[0]


def run_length(n_timesteps: int, steps_per_iteration: int | None) -> int:
    """The env steps a run of ``n_timesteps`` takes: whole iterations where it has them (one is never cut short)."""
    if not steps_per_iteration or steps_per_iteration <= 0:
        return n_timesteps
    return max(math.ceil(n_timesteps / steps_per_iteration), 1) * steps_per_iteration


def run_plan(model: BaseAlgorithm, n_timesteps: int) -> str | None:
    """One line saying what a run of ``n_timesteps`` env steps of an iterating algorithm (one with
    ``steps_per_iteration``) will do, printed before it starts: an iteration is never cut short, and its finetune and
    propagation phases print nothing until it ends. ``None`` for other algorithms."""
    steps = getattr(model, "steps_per_iteration", None)
    if not isinstance(steps, int) or steps <= 0:
        return None
    length = run_length(n_timesteps, steps)
    queries = getattr(model, "queries_per_iteration", 0)
    return (
        f"{type(model).__name__}: {length // steps} iteration(s) of {steps} env steps, {length} in all"
        f"{f' (-n {n_timesteps} rounded up to whole iterations)' if length != n_timesteps else ''}; "
        f"each collects its steps, queries {queries} segments, then trains (finetune, propagation), and the logs "
        "come at its end"
    )


class ICoProExperimentManager(ExperimentManager):
    """rl-zoo3's ExperimentManager with spec building, evaluation wrappers and true-reward logging.

    Takes ExperimentManager's arguments, and:

    :param evaluate_short_runs: whether a run shorter than the evaluation interval (rl-zoo3's ``--eval-freq``,
        25000 steps unless given) is evaluated once at its end instead of never (``sb3_icopro.train`` sets it when the
        command line gives no ``--eval-freq``), so that it logs ``eval/mean_true_reward``
    """

    def __init__(self, *args: Any, evaluate_short_runs: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.evaluate_short_runs = evaluate_short_runs
        self.steps_per_iteration: int | None = None  # the config's, read with the hyperparameters
        if self.algo in ALGOS and self.algo not in rl_zoo3.utils.ALGOS:
            register_algos()
        if kwargs.get("config") is None and self.algo in ALGOS:
            self.config = str(config_path(self.algo))
        if self.optimize_hyperparameters and self.algo not in HYPERPARAMS_SAMPLER:
            raise ValueError(
                f"rl-zoo3 has no hyperparameter sampler for {self.algo!r}: add one to "
                "rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER (and HYPERPARAMS_CONVERTER) before optimising, "
                "as sb3_icopro.zoo.optimize does for its algorithms"
            )
        self.eval_env_wrapper: Callable | None = None

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """rl-zoo3's hyperparameters, with ``--trial-id 0`` loaded too (rl-zoo3 tests ``self.trial_id``, so it skips
        trial 0); the command line's ``-params`` still take precedence over the trial's."""
        hyperparams, saved_hyperparams = super().read_hyperparameters()
        if self.storage and self.study_name and self.trial_id == 0:
            print("Loading trial 0 from Optuna study...")
            hyperparams.update(self.load_trial(self.storage, self.study_name, 0))
            hyperparams.update(self.custom_hyperparams or {})
            saved_hyperparams = OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))
        return hyperparams, saved_hyperparams

    def _preprocess_hyperparams(
        self, hyperparams: dict[str, Any]
    ) -> tuple[dict[str, Any], Callable | None, list[BaseCallback], Callable | None]:
        # A shallow copy, and new values only: the saved config.yml shares the original values.
        hyperparams = dict(hyperparams)
        eval_wrapper = hyperparams.pop(EVAL_ENV_WRAPPER_KEY, None)
        if hyperparams.get("callback") is not None:
            hyperparams["callback"] = build_callback_specs(hyperparams["callback"])
        model_kwargs, env_wrapper, callbacks, vec_env_wrapper = super()._preprocess_hyperparams(hyperparams)
        # Specs anywhere in a hyperparameter are built, e.g. policy_kwargs: {features_extractor_class: {class: ...}}.
        model_kwargs = {key: build_from_spec(value) for key, value in model_kwargs.items()}
        self._check_labeler(model_kwargs, callbacks)
        self.steps_per_iteration = model_kwargs.get("steps_per_iteration")
        self.eval_env_wrapper = get_wrapper_class({"env_wrapper": eval_wrapper}) if eval_wrapper is not None else None
        return model_kwargs, env_wrapper, callbacks, vec_env_wrapper

    def _check_labeler(self, model_kwargs: dict[str, Any], callbacks: list[BaseCallback]) -> None:
        """Fail now, not at the end of the first iteration, when a run that queries has no labeler."""
        queries = model_kwargs.get("queries_per_iteration", 1)
        given = model_kwargs.get("labeler") is not None or any(isinstance(c, LabelerCallback) for c in callbacks)
        if self.algo in ALGOS and queries != 0 and not given:
            raise MissingLabelerError(
                f"{self.algo} on {self.env_name.gym_id} has no labeler: give one in the config "
                "(labeler: {class: ..., kwargs: ...}), on the command line "
                '(-params \'labeler:{"class": "sb3_icopro.labelers.OracleLabeler", "method": "from_checkpoint", '
                '"kwargs": {"path": "oracle.zip"}}\'), through a sb3_icopro.labelers.LabelerCallback in callback:, '
                "or set queries_per_iteration:0 to train from the labels already held"
            )

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> VecEnv:
        wrapper = self.eval_env_wrapper if eval_env and self.eval_env_wrapper is not None else self.env_wrapper
        with true_reward_monitors(), replaced(self, "env_wrapper", wrapper):
            return super().create_envs(n_envs, eval_env=eval_env, no_log=no_log)

    def learn(self, model: BaseAlgorithm) -> None:
        """rl-zoo3's training; then the labeler is closed if it holds resources (the web labeler's server)."""
        plan = run_plan(model, int(self.n_timesteps))
        if plan is not None and self.verbose > 0:
            print(plan, flush=True)
        try:
            super().learn(model)
        finally:
            close = getattr(getattr(model, "labeler", None), "close", None)
            if callable(close):
                close()

    def hyperparameters_optimization(self) -> None:
        """rl-zoo3's search, each trial scored on its true return, with this package's samplers fitted to the run."""
        with contextlib.ExitStack() as stack:
            stack.enter_context(replaced(rl_zoo3.exp_manager, "TrialEvalCallback", TrueRewardTrialEvalCallback))
            if self.algo in SAMPLERS:
                sampler = fitted_to_run(SAMPLERS[self.algo], self._hyperparams, self.n_timesteps)
                stack.enter_context(replaced_item(HYPERPARAMS_SAMPLER, self.algo, sampler))
            super().hyperparameters_optimization()

    def create_callbacks(self) -> None:
        length = run_length(int(self.n_timesteps), self.steps_per_iteration)
        if self.evaluate_short_runs and 0 < length < self.eval_freq:
            # rl-zoo3 divides it by n_envs next; the run's last step is then at least this far.
            self.eval_freq = length
        # rl-zoo3 builds its EvalCallback in this method: have it build ours.
        with replaced(rl_zoo3.exp_manager, "EvalCallback", TrueRewardEvalCallback):
            super().create_callbacks()
        if not any(isinstance(callback, TrueRewardLoggerCallback) for callback in self.callbacks):
            self.callbacks.append(TrueRewardLoggerCallback())
