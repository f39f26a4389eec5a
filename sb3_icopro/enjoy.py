"""Watch or evaluate a trained agent with rl-zoo3's ``enjoy``, this package's algorithms and tasks registered.

    python -m sb3_icopro.enjoy --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1 -f logs --no-render -n 2000

Every rl-zoo3 ``enjoy`` flag works, and ``--version`` prints this package's version. Four differences from rl-zoo3's own run:

- models are loaded only to act (:func:`~sb3_icopro.zoo.algos.load_for_acting`): no replay or labeled buffer is
  allocated and no label is read;
- the env is wrapped with the config's ``eval_env_wrapper`` when it has one, else its ``env_wrapper``;
- the true return of each episode is printed beside rl-zoo3's (proxy) episode reward, with the mean at the end;
- torch uses one thread unless ``--num-threads`` is given (as in :mod:`sb3_icopro.train`).
"""

from __future__ import annotations

import sys
import types
from typing import Any

import numpy as np
import rl_zoo3.utils
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

import sb3_icopro.envs  # noqa: F401  (registers the sb3_icopro/... ids)
from sb3_icopro.cli import with_default_threads, zoo_script_argv
from sb3_icopro.envs.proxy import TRUE_EPISODE_RETURN_KEY
from sb3_icopro.zoo.algos import ALGOS, acting_class, register_algos
from sb3_icopro.zoo.experiment import EVAL_ENV_WRAPPER_KEY, replaced


def _import_rl_zoo3_enjoy() -> types.ModuleType:
    """``rl_zoo3.enjoy``, also where ``requests`` is missing (rl-zoo3 2.9's hub downloader needs it).

    Only downloads from the Hugging Face hub (``-f rl-trained-agents``) use the downloader; without ``requests`` it
    is replaced by one that says what to install.
    """
    try:
        import rl_zoo3.enjoy
    except ModuleNotFoundError as error:
        if error.name != "requests":
            raise
        hub = types.ModuleType("rl_zoo3.load_from_hub")

        def download_from_hub(*args: Any, **kwargs: Any) -> None:
            raise ImportError("Downloading agents from the Hugging Face hub needs requests: pip install requests")

        hub.download_from_hub = download_from_hub  # type: ignore[attr-defined]
        sys.modules["rl_zoo3.load_from_hub"] = hub
        import rl_zoo3.enjoy
    return rl_zoo3.enjoy


class VecTrueReturnPrinter(VecEnvWrapper):
    """Prints the true return of every episode that ends, and their mean when closed.

    :param venv: the vectorised env, with :class:`~sb3_icopro.envs.ProxyRewardWrapper` inside
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.true_returns: list[float] = []

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if TRUE_EPISODE_RETURN_KEY in info:
                self.true_returns.append(float(info[TRUE_EPISODE_RETURN_KEY]))
                print(f"True episode return: {self.true_returns[-1]:.2f}")
        return obs, rewards, dones, infos

    def close(self) -> None:
        if self.true_returns:
            mean, std = np.mean(self.true_returns), np.std(self.true_returns)
            print(f"{len(self.true_returns)} episodes, mean true return: {mean:.2f} +/- {std:.2f}")
        super().close()


# rl-zoo3's own functions, kept here because sb3_icopro.record_video puts the two below in their place.
_get_saved_hyperparams = rl_zoo3.utils.get_saved_hyperparams
_create_test_env = rl_zoo3.utils.create_test_env


def _saved_hyperparams_for_eval(*args: Any, **kwargs: Any) -> tuple[dict[str, Any], str | None]:
    hyperparams, stats_path = _get_saved_hyperparams(*args, **kwargs)
    if hyperparams.get(EVAL_ENV_WRAPPER_KEY) is not None:
        hyperparams["env_wrapper"] = hyperparams[EVAL_ENV_WRAPPER_KEY]
    hyperparams.pop(EVAL_ENV_WRAPPER_KEY, None)
    return hyperparams, stats_path


def _test_env_with_true_returns(*args: Any, **kwargs: Any) -> VecEnv:
    return VecTrueReturnPrinter(_create_test_env(*args, **kwargs))


def main(argv: list[str] | None = None) -> None:
    """Run rl-zoo3's enjoy on ``argv`` (default: the command line)."""
    arguments = with_default_threads(zoo_script_argv(argv))
    enjoy = _import_rl_zoo3_enjoy()
    register_algos({name: acting_class(algo_class) for name, algo_class in ALGOS.items()})
    with (
        replaced(sys, "argv", arguments),
        replaced(enjoy, "get_saved_hyperparams", _saved_hyperparams_for_eval),
        replaced(enjoy, "create_test_env", _test_env_with_true_returns),
    ):
        enjoy.enjoy()


if __name__ == "__main__":
    main()
