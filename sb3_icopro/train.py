"""Train with rl-zoo3's command line, this package's algorithms and tasks registered.

    python -m sb3_icopro.train --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1 -conf zoo_configs/icopro.yml

Every rl-zoo3 ``train`` flag works (``--seed``, ``-n``, ``--eval-freq``, ``--save-freq``, ``-i``,
``--tensorboard-log``, ``--progress``, ``-params``, ...); ``python -m sb3_icopro.train --help`` lists them, and
``--version`` prints this package's version. The run is rl-zoo3's own, with
:class:`~sb3_icopro.zoo.experiment.ICoProExperimentManager` as its experiment manager, and three defaults of its own:

- torch uses one thread (``--num-threads 1``, :data:`~sb3_icopro.cli.DEFAULT_NUM_THREADS`) unless the command line
  sets ``--num-threads`` (``-1``: torch's default);
- without ``--eval-freq``, a run shorter than rl-zoo3's evaluation interval is evaluated once, at its end, so that
  it logs ``eval/mean_true_reward``;
- a config that queries labels without a labeler ends with a one-line message (exit status 1), not a traceback.
"""

from __future__ import annotations

import functools
import sys

import rl_zoo3.train

import sb3_icopro.envs  # noqa: F401  (registers the sb3_icopro/... ids)
from sb3_icopro.cli import flag_given, with_default_threads, zoo_script_argv
from sb3_icopro.zoo.algos import register_algos
from sb3_icopro.zoo.experiment import ICoProExperimentManager, MissingLabelerError, replaced

EVAL_FREQ_FLAG = "--eval-freq"
HELP_FLAGS = ("-h", "--help")
TASKS_HINT = (
    "The package's tasks and the algorithms configured for each: python -m sb3_icopro.configs list "
    "(e.g. --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1)."
)


def main(argv: list[str] | None = None) -> None:
    """Run rl-zoo3's train on ``argv`` (default: the command line)."""
    arguments = with_default_threads(zoo_script_argv(argv))
    register_algos()
    manager = functools.partial(ICoProExperimentManager, evaluate_short_runs=not flag_given(arguments[1:], EVAL_FREQ_FLAG))
    try:
        with replaced(sys, "argv", arguments), replaced(rl_zoo3.train, "ExperimentManager", manager):
            rl_zoo3.train.train()
    except MissingLabelerError as error:
        sys.exit(f"error: {error}")
    finally:
        if any(argument in HELP_FLAGS for argument in arguments[1:]):
            print(f"\n{TASKS_HINT}")


if __name__ == "__main__":
    main()
