"""The true return beside the proxy return, in training logs and in evaluations.

:class:`~sb3_icopro.envs.ProxyRewardWrapper` puts both returns in ``info`` when an episode ends; these read them
there, so they work whatever the Monitor sits above or below (SB3's ``rollout/ep_rew_mean`` is the proxy return
when the Monitor wraps the proxy, the raw score for Atari where it sits below the preprocessing).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_icopro.envs.proxy import PROXY_EPISODE_RETURN_KEY, TRUE_EPISODE_RETURN_KEY


class TrueRewardLoggerCallback(BaseCallback):
    """Log ``rollout/ep_true_rew_mean`` and ``rollout/ep_proxy_rew_mean`` beside SB3's ``rollout/ep_rew_mean``.

    :param stats_window_size: number of recent episodes averaged; ``None`` takes the model's own
        (SB3's ``stats_window_size``, 100 by default)
    :param verbose: verbosity level
    """

    def __init__(self, stats_window_size: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.stats_window_size = stats_window_size
        self.true_returns: deque[float] = deque()
        self.proxy_returns: deque[float] = deque()

    def _init_callback(self) -> None:
        size = self.stats_window_size or getattr(self.model, "_stats_window_size", 100)
        self.true_returns = deque(self.true_returns, maxlen=size)
        self.proxy_returns = deque(self.proxy_returns, maxlen=size)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if TRUE_EPISODE_RETURN_KEY in info:
                self.true_returns.append(float(info[TRUE_EPISODE_RETURN_KEY]))
            if PROXY_EPISODE_RETURN_KEY in info:
                self.proxy_returns.append(float(info[PROXY_EPISODE_RETURN_KEY]))
        # SB3 dumps the logs on steps that end an episode: have the means recorded by then.
        if np.any(self.locals.get("dones", False)):
            self._record()
        return True

    def _on_rollout_end(self) -> None:
        self._record()

    def _record(self) -> None:
        if self.true_returns:
            self.logger.record("rollout/ep_true_rew_mean", float(np.mean(self.true_returns)))
        if self.proxy_returns:
            self.logger.record("rollout/ep_proxy_rew_mean", float(np.mean(self.proxy_returns)))


class _EpisodeReturns:
    """An ``evaluate_policy`` callback that keeps the true and proxy returns of the episodes it counts."""

    def __init__(self) -> None:
        self.true_returns: list[float] = []
        self.proxy_returns: list[float] = []

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        info: Mapping[str, Any] = locals_["info"]
        if TRUE_EPISODE_RETURN_KEY in info:
            self.true_returns.append(float(info[TRUE_EPISODE_RETURN_KEY]))
        if PROXY_EPISODE_RETURN_KEY in info:
            self.proxy_returns.append(float(info[PROXY_EPISODE_RETURN_KEY]))


@dataclass(frozen=True)
class TrueRewardEvaluation:
    """Returns of evaluation episodes.

    :param true_returns: (n_episodes,) true return of each episode (empty when the env has no proxy wrapper)
    :param proxy_returns: (n_episodes,) proxy return of each episode (empty likewise)
    :param episode_rewards: (n_episodes,) SB3's ``evaluate_policy`` returns (those of the Monitor)
    :param episode_lengths: (n_episodes,) lengths, in steps
    """

    true_returns: np.ndarray
    proxy_returns: np.ndarray
    episode_rewards: np.ndarray
    episode_lengths: np.ndarray

    @property
    def mean_true_reward(self) -> float:
        return float(np.mean(self.true_returns)) if len(self.true_returns) else math.nan


def evaluate_true_reward(
    model: BaseAlgorithm | Any, env: GymEnv, n_eval_episodes: int = 10, deterministic: bool = True
) -> TrueRewardEvaluation:
    """SB3's ``evaluate_policy``, keeping the true and proxy return of every episode.

    :param model: anything with SB3's ``predict``
    :param env: the evaluation env, with a :class:`~sb3_icopro.envs.ProxyRewardWrapper` (and ideally a Monitor)
    :param n_eval_episodes: episodes to play
    :param deterministic: greedy actions
    """
    returns = _EpisodeReturns()
    rewards, lengths = evaluate_policy(
        model, env, n_eval_episodes=n_eval_episodes, deterministic=deterministic, return_episode_rewards=True, callback=returns
    )
    return TrueRewardEvaluation(
        np.array(returns.true_returns), np.array(returns.proxy_returns), np.array(rewards), np.array(lengths)
    )


class TrueRewardEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that also logs ``eval/mean_true_reward`` and ``eval/mean_proxy_reward``.

    The best model is still chosen on ``eval/mean_reward``, as SB3 does. With ``log_path``, the true returns of
    each evaluation are saved to ``evaluations_true_reward.npz`` (``timesteps``, ``results``) beside SB3's
    ``evaluations.npz``. Takes ``EvalCallback``'s arguments.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._returns = _EpisodeReturns()
        self.last_mean_true_reward = math.nan
        self.evaluations_true_results: list[list[float]] = []
        self.evaluations_true_timesteps: list[int] = []

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._returns = _EpisodeReturns()
        keep_training = super()._on_step()
        if evaluating and self._returns.true_returns:
            self.evaluations_true_results.append(self._returns.true_returns)
            self.evaluations_true_timesteps.append(self.num_timesteps)
            if self.log_path is not None:
                np.savez(
                    f"{self.log_path}_true_reward",
                    timesteps=self.evaluations_true_timesteps,
                    results=np.array(self.evaluations_true_results),
                )
            if self.verbose >= 1:
                print(f"Eval num_timesteps={self.num_timesteps}, true episode_reward={self.last_mean_true_reward:.2f}")
        return keep_training

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        n_true, n_proxy = len(self._returns.true_returns), len(self._returns.proxy_returns)
        self._returns(locals_, globals_)
        # Recorded as episodes come in: EvalCallback dumps the logs before _on_step returns.
        if len(self._returns.true_returns) > n_true:
            self.last_mean_true_reward = float(np.mean(self._returns.true_returns))
            self.logger.record("eval/mean_true_reward", self.last_mean_true_reward)
            self.logger.record("eval/std_true_reward", float(np.std(self._returns.true_returns)))
        if len(self._returns.proxy_returns) > n_proxy:
            self.logger.record("eval/mean_proxy_reward", float(np.mean(self._returns.proxy_returns)))
