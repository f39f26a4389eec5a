"""A short ICoPro run that shows the method at work: ``python -m sb3_icopro.demo``.

CartPole with an uninformative proxy reward (always 0): the agent can only learn from the corrections of a
simulated labeler (a scripted controller). Plain DQN on the same proxy reward is run beside it for comparison.
torch uses one thread unless ``--num-threads`` says otherwise: the networks are small, and on a machine shared with
other jobs torch's default (a thread a core) makes them several times slower.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_icopro import ICoPro, OracleLabeler
from sb3_icopro.cli import DEFAULT_NUM_THREADS, add_version_flag
from sb3_icopro.envs import ProxyRewardWrapper, zero_reward
from sb3_icopro.experts import CartPoleExpert

ENV_ID = "CartPole-v1"


def make_proxy_env() -> gym.Env:
    """CartPole whose reward the agent sees is always 0 (the true reward stays in ``info``)."""
    return ProxyRewardWrapper(gym.make(ENV_ID), zero_reward)


def true_return(model: object, n_episodes: int, seed: int) -> tuple[float, float]:
    """Mean and std of the true CartPole return of ``model``'s greedy policy."""
    env = Monitor(gym.make(ENV_ID))
    env.reset(seed=seed + 1000)
    mean, std = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)  # type: ignore[arg-type]
    return float(mean), float(std)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version_flag(parser)
    parser.add_argument("--timesteps", type=int, default=5000, help="env steps of each run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--no-baseline", action="store_true", help="skip the DQN-on-proxy comparison")
    parser.add_argument(
        "--num-threads", type=int, default=DEFAULT_NUM_THREADS, help="torch's intra-op threads (-1: torch's default)"
    )
    args = parser.parse_args(argv)
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)

    expert = CartPoleExpert()
    model = ICoPro(
        "MlpPolicy",
        make_proxy_env(),
        labeler=OracleLabeler(expert, corrections_per_segment=1),
        steps_per_iteration=500,
        segment_length=10,
        queries_per_iteration=10,
        propagation_recent_iterations=10,
        n_steps=5,
        seed=args.seed,
    )
    print(f"ICoPro on {ENV_ID} with proxy reward 0, {args.timesteps} env steps:")
    start = time.time()
    model.learn(args.timesteps, progress_bar=True)
    seconds = time.time() - start
    labels = model.labeled_buffer
    icopro_mean, icopro_std = true_return(model, args.eval_episodes, args.seed)
    print(f"\n{ENV_ID}, proxy reward = 0 everywhere, {args.timesteps} env steps, seed {args.seed}")
    print(
        f"ICoPro: true return {icopro_mean:.1f} +- {icopro_std:.1f} over {args.eval_episodes} episodes "
        f"({model.iteration} iterations, {len(labels)} labels of which {labels.n_corrections} corrections, "
        f"{seconds:.0f} s)"
    )
    expert_mean, _ = true_return(expert, args.eval_episodes, args.seed)
    print(f"Labeler (scripted CartPole controller) as a policy: true return {expert_mean:.1f}")
    if not args.no_baseline:
        dqn = DQN("MlpPolicy", make_proxy_env(), learning_starts=500, seed=args.seed)
        print(f"DQN on the same proxy reward, no labels, {args.timesteps} env steps:")
        dqn.learn(args.timesteps, progress_bar=True)
        dqn_mean, dqn_std = true_return(dqn, args.eval_episodes, args.seed)
        print(f"DQN on the same proxy reward, no labels: true return {dqn_mean:.1f} +- {dqn_std:.1f}")
    agreement = np.mean(
        model.predict(labels.observations[: len(labels)], deterministic=True)[0] == labels.actions[: len(labels)]  # type: ignore[attr-defined,index]
    )
    print(f"ICoPro's greedy action agrees with {100 * agreement:.0f}% of its labels")


if __name__ == "__main__":
    main()
