"""Train with rl-zoo3's command line, this package's algorithms and tasks registered.

    python -m sb3_icopro.train --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1 -conf zoo_configs/icopro.yml

Every rl-zoo3 ``train`` flag works (``--seed``, ``-n``, ``--eval-freq``, ``--save-freq``, ``-i``,
``--tensorboard-log``, ``--progress``, ``-params``, ...); ``python -m sb3_icopro.train --help`` lists them, and
``--version`` prints this package's version. The run is rl-zoo3's own, with
:class:`~sb3_icopro.zoo.experiment.ICoProExperimentManager` as its experiment manager.
"""

from __future__ import annotations

import sys

import rl_zoo3.train

import sb3_icopro.envs  # noqa: F401  (registers the sb3_icopro/... ids)
from sb3_icopro.cli import zoo_script_argv
from sb3_icopro.zoo.algos import register_algos
from sb3_icopro.zoo.experiment import ICoProExperimentManager, replaced


def main(argv: list[str] | None = None) -> None:
    """Run rl-zoo3's train on ``argv`` (default: the command line)."""
    arguments = zoo_script_argv(argv)
    register_algos()
    with replaced(sys, "argv", arguments), replaced(rl_zoo3.train, "ExperimentManager", ICoProExperimentManager):
        rl_zoo3.train.train()


if __name__ == "__main__":
    main()
