"""SB3's Monitor, counting the true return: what rl-zoo3's plots, evaluations and model selection read.

Everything in SB3 and rl-zoo3 that reports "the episode reward" reads the Monitor: ``rollout/ep_rew_mean``,
``evaluate_policy`` (so ``EvalCallback``'s ``best_model.zip`` and ``evaluations.npz``, and rl-zoo3's optuna
objective), and the ``monitor.csv`` files that ``rl_zoo3.plots.plot_train`` draws. SB3's own convention for Atari
is that the Monitor sits below the reward clipping, so it reports the game score rather than the clipped reward the
agent learns from. :class:`TrueRewardMonitor` keeps that convention for every task with a proxy: its ``r`` is the
true return, and the proxy return the agent saw is recorded beside it as ``proxy_r``.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any, SupportsFloat

import gymnasium as gym
import stable_baselines3.common.env_util
from stable_baselines3.common.monitor import Monitor, ResultsWriter

from sb3_icopro.envs.proxy import TRUE_REWARD_KEY

PROXY_RETURN_KEY = "proxy_r"
"""The proxy return of an episode, beside the Monitor's ``r`` (``info["episode"]`` and the ``monitor.csv`` column)."""


class TrueRewardMonitor(Monitor):
    """SB3's ``Monitor`` whose episode return ``r`` is the true return; the proxy return is ``proxy_r`` beside it.

    The reward the agent gets is unchanged (the proxy). Where a :class:`~sb3_icopro.envs.ProxyRewardWrapper` sits
    below, each step's true reward is its ``info["true_reward"]``; ``info["episode"]`` and each row of the CSV then
    hold ``r`` (true return), ``proxy_r`` (proxy return), ``l`` and ``t``. Where none sits below (a plain env, or
    Atari, whose proxy wraps the Monitor), the env's reward is the true reward: ``r`` is its sum, as with SB3's
    Monitor, and ``proxy_r`` is left out of ``info["episode"]`` and empty in the CSV (NaN in ``load_results``).

    Takes SB3's ``Monitor`` arguments.
    """

    def __init__(
        self,
        env: gym.Env,
        filename: str | None = None,
        allow_early_resets: bool = True,
        reset_keywords: tuple[str, ...] = (),
        info_keywords: tuple[str, ...] = (),
        override_existing: bool = True,
    ) -> None:
        # SB3's writer would write each row before the true return is in it: this class writes the rows itself.
        super().__init__(env, None, allow_early_resets, reset_keywords, info_keywords, override_existing)
        self.true_rewards: list[float] = []
        self.true_results_writer: ResultsWriter | None = None
        if filename is not None:
            self.true_results_writer = ResultsWriter(
                filename,
                header={"t_start": self.t_start, "env_id": str(env.spec.id if env.spec is not None else None)},
                extra_keys=(PROXY_RETURN_KEY, *reset_keywords, *info_keywords),
                override_existing=override_existing,
            )

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.true_rewards = []
        return super().reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = super().step(action)
        self.true_rewards.append(float(info.get(TRUE_REWARD_KEY, reward)))
        if terminated or truncated:
            episode = info["episode"]  # SB3's record of the episode, whose "r" is the sum of the rewards above
            true_return = sum(self.true_rewards)
            if TRUE_REWARD_KEY in info:
                episode[PROXY_RETURN_KEY] = episode["r"]
            episode["r"] = round(true_return, 6)
            self.episode_returns[-1] = true_return
            if self.true_results_writer is not None:
                self.true_results_writer.write_row(episode)
        return observation, reward, terminated, truncated, info

    def close(self) -> None:
        super().close()
        if self.true_results_writer is not None:
            self.true_results_writer.close()


_MONITOR_LOCK = threading.RLock()


@contextlib.contextmanager
def true_reward_monitors() -> Iterator[None]:
    """Within this context, SB3's ``make_vec_env`` wraps each env in a :class:`TrueRewardMonitor`.

    SB3's ``make_vec_env`` (and so rl-zoo3's ``create_envs``, which calls it) has no argument for the Monitor's
    class; it names ``Monitor`` when it builds each env, and a ``SubprocVecEnv`` takes its env factories (and that
    name with them) to its workers when it starts them, inside the call. Threads entering this context run one at a
    time.

        with true_reward_monitors():
            env = make_vec_env("sb3_icopro/CartPoleZeroProxy-v1", n_envs=2, monitor_dir="logs")
    """
    with _MONITOR_LOCK:
        module = stable_baselines3.common.env_util
        previous = module.Monitor  # type: ignore[attr-defined]
        module.Monitor = TrueRewardMonitor  # type: ignore[attr-defined,misc]
        try:
            yield
        finally:
            module.Monitor = previous  # type: ignore[attr-defined,misc]
