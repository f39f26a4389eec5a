"""The true return beside the proxy return, in training logs and in evaluations.

:class:`~sb3_icopro.envs.ProxyRewardWrapper` puts both returns in ``info`` when an episode ends; these read them
there, so they work whatever the Monitor sits above or below. What SB3's own ``rollout/ep_rew_mean`` and
``eval/mean_reward`` mean depends on that Monitor: the true return with :class:`~sb3_icopro.envs.TrueRewardMonitor`
(which ``sb3_icopro.train`` uses) and for Atari, where SB3's Monitor sits below the preprocessing; the proxy return
where SB3's Monitor wraps the proxy.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, is_vecenv_wrapped

from sb3_icopro.envs.proxy import PROXY_EPISODE_RETURN_KEY, TRUE_EPISODE_RETURN_KEY, TRUE_REWARD_KEY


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
        """Mean true return (NaN without episodes)."""
        return float(np.mean(self.true_returns)) if len(self.true_returns) else math.nan

    @property
    def std_true_reward(self) -> float:
        """Standard deviation of the true return (NaN without episodes)."""
        return float(np.std(self.true_returns)) if len(self.true_returns) else math.nan

    @property
    def mean_proxy_reward(self) -> float:
        """Mean proxy return (NaN without episodes)."""
        return float(np.mean(self.proxy_returns)) if len(self.proxy_returns) else math.nan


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


def evaluate_actor(
    act: Callable[[Any, dict[str, Any]], Any],
    venv: VecEnv,
    n_eval_episodes: int,
    episode_ends: list[dict[str, Any]] | None = None,
) -> TrueRewardEvaluation:
    """:func:`evaluate_true_reward` for a policy that reads the step's ``info`` (a scripted expert, say):
    ``act(obs, info)`` plays ``n_eval_episodes`` episodes on ``venv``, whose step ``info`` holds the true reward
    (a :class:`~sb3_icopro.envs.ProxyRewardWrapper` inside).

    An episode's true return is the sum of its steps' true rewards, its proxy return (also its ``episode_rewards``
    entry) the sum of the rewards ``venv`` returns, and it ends where ``venv`` says it is done.

    :param act: the action for ``obs``, ``venv``'s batched observation, where ``info`` is the info of the step that led
        to it (the reset's info at an episode start)
    :param venv: a VecEnv holding one env
    :param n_eval_episodes: episodes to play
    :param episode_ends: if given, each episode's ``{"length": steps, "info": its last step's info}`` is appended
    """
    true_returns: list[float] = []
    proxy_returns: list[float] = []
    lengths: list[int] = []
    obs = venv.reset()
    reset_infos = venv.unwrapped.reset_infos  # VecFrameStack does not pass them on
    info = reset_infos[0]
    true_return = proxy_return = 0.0
    length = 0
    while len(true_returns) < n_eval_episodes:
        obs, rewards, dones, infos = venv.step(np.array([act(obs, info)]))
        true_return += float(infos[0][TRUE_REWARD_KEY])
        proxy_return += float(rewards[0])
        length += 1
        info = reset_infos[0] if dones[0] else infos[0]
        if dones[0]:
            true_returns.append(true_return)
            proxy_returns.append(proxy_return)
            lengths.append(length)
            if episode_ends is not None:
                episode_ends.append({"length": length, "info": infos[0]})
            true_return = proxy_return = 0.0
            length = 0
    return TrueRewardEvaluation(np.array(true_returns), np.array(proxy_returns), np.array(proxy_returns), np.array(lengths))


class TrueRewardEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` judged on the true return, with the proxy return recorded beside it.

    SB3 takes an evaluation episode's return from the eval env's Monitor: with
    :class:`~sb3_icopro.envs.TrueRewardMonitor` (what ``sb3_icopro.train`` builds) it is the true return, so
    ``eval/mean_reward``, ``best_mean_reward``, ``last_mean_reward``, ``best_model.zip`` and the ``results`` of
    ``evaluations.npz`` are all true returns. This callback checks that they are: an eval env with a
    :class:`~sb3_icopro.envs.ProxyRewardWrapper` whose Monitor counts another return (SB3's Monitor above the proxy)
    or that has no Monitor raises a ``ValueError`` at the first episode, before a best model is chosen on the proxy.

    Beside SB3's keys it logs ``eval/mean_true_reward``, ``eval/std_true_reward`` and ``eval/mean_proxy_reward``,
    and adds ``proxy_results`` ((n_evaluations, n_eval_episodes) proxy returns) to ``evaluations.npz``. Takes
    ``EvalCallback``'s arguments.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._returns = _EpisodeReturns()
        self._monitored = True
        self.last_mean_true_reward = math.nan
        self.last_mean_proxy_reward = math.nan
        self.evaluations_proxy_results: list[list[float]] = []

    def _init_callback(self) -> None:
        super()._init_callback()
        # The test evaluate_policy makes to take episode returns from a Monitor rather than summing the rewards.
        self._monitored = is_vecenv_wrapped(self.eval_env, VecMonitor) or self.eval_env.env_is_wrapped(Monitor)[0]

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._returns = _EpisodeReturns()
        keep_training = super()._on_step()
        if evaluating and self._returns.proxy_returns:
            self.last_mean_proxy_reward = float(np.mean(self._returns.proxy_returns))
            if self.verbose >= 1:
                print(f"Eval num_timesteps={self.num_timesteps}, proxy episode_reward={self.last_mean_proxy_reward:.2f}")
            if self.log_path is not None:
                self._save_proxy_results(self._returns.proxy_returns)
        return keep_training

    def _save_proxy_results(self, proxy_returns: list[float]) -> None:
        """Add this evaluation's proxy returns to the ``evaluations.npz`` SB3 has just written."""
        if len(self.evaluations_proxy_results) != len(self.evaluations_results) - 1:
            return  # an earlier evaluation had none: rows would not line up with SB3's
        if len(proxy_returns) != len(self.evaluations_results[-1]):
            return
        self.evaluations_proxy_results.append(proxy_returns)
        assert self.log_path is not None
        with np.load(f"{self.log_path}.npz") as saved:
            arrays = dict(saved)
        np.savez(self.log_path, **arrays, proxy_results=np.array(self.evaluations_proxy_results))

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info: Mapping[str, Any] = locals_["info"]
        if locals_["done"] and TRUE_EPISODE_RETURN_KEY in info:
            self._check_counts_true_return(info)
        n_true, n_proxy = len(self._returns.true_returns), len(self._returns.proxy_returns)
        self._returns(locals_, globals_)
        # Recorded as episodes come in: EvalCallback dumps the logs before _on_step returns.
        if len(self._returns.true_returns) > n_true:
            self.last_mean_true_reward = float(np.mean(self._returns.true_returns))
            self.logger.record("eval/mean_true_reward", self.last_mean_true_reward)
            self.logger.record("eval/std_true_reward", float(np.std(self._returns.true_returns)))
        if len(self._returns.proxy_returns) > n_proxy:
            self.logger.record("eval/mean_proxy_reward", float(np.mean(self._returns.proxy_returns)))

    def _check_counts_true_return(self, info: Mapping[str, Any]) -> None:
        """Raise unless SB3 will count this episode's true return (what the Monitor put in ``info["episode"]``)."""
        true_return = float(info[TRUE_EPISODE_RETURN_KEY])
        fix = (
            "SB3 would choose the best model (and rl-zoo3 score a trial) on the proxy. Wrap each evaluation env in "
            "sb3_icopro.envs.TrueRewardMonitor instead of SB3's Monitor, e.g. build it with SB3's make_vec_env inside "
            "`with sb3_icopro.envs.true_reward_monitors():`"
        )
        if not self._monitored:
            raise ValueError(f"The evaluation env has no Monitor, so SB3 sums the rewards it returns (the proxy): {fix}")
        if "episode" not in info:
            return  # the Monitor's episode goes on (e.g. Atari's life loss above it): SB3 counts nothing yet
        counted = float(info["episode"]["r"])
        if not math.isclose(counted, true_return, rel_tol=1e-6, abs_tol=1e-5):
            raise ValueError(
                f"The evaluation env's Monitor counts an episode return of {counted} where the true return is "
                f"{true_return}: {fix}"
            )
