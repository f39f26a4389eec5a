"""Record a video of a trained agent with rl-zoo3's ``record_video``, this package's algorithms and tasks registered.

    python -m sb3_icopro.record_video --algo icopro --env sb3_icopro/CartPoleZeroProxy-v1 -f logs -n 1000

Every rl-zoo3 ``record_video`` flag works (``-o`` the output folder, default ``<run folder>/videos``; ``-n`` the
number of frames; ``--exp-id``, ``--load-best``, ``--load-checkpoint``, ...), and ``--version`` prints this
package's version. As in :mod:`sb3_icopro.enjoy`, models are loaded only to act, the env is wrapped with the
config's ``eval_env_wrapper`` when it has one, and the true return of each episode that ends is printed.

The frames come from the env's ``rgb_array`` render mode, which needs no display; the classic-control tasks draw
them with pygame (installed with the ``envs`` extra) and SB3's ``VecVideoRecorder`` writes them with moviepy (a
dependency of rl-zoo3). rl-zoo3 keeps this script under ``if __name__ == "__main__"``, so it is run as rl-zoo3's
module with this package's algorithms in rl-zoo3's table.
"""

from __future__ import annotations

import runpy
import sys

import rl_zoo3.utils

import sb3_icopro.envs  # noqa: F401  (registers the sb3_icopro/... ids)
from sb3_icopro.cli import zoo_script_argv
from sb3_icopro.enjoy import _saved_hyperparams_for_eval, _test_env_with_true_returns
from sb3_icopro.zoo.algos import ALGOS, acting_class, register_algos
from sb3_icopro.zoo.experiment import replaced


def main(argv: list[str] | None = None) -> None:
    """Run rl-zoo3's record_video on ``argv`` (default: the command line)."""
    arguments = zoo_script_argv(argv)
    register_algos({name: acting_class(algo_class) for name, algo_class in ALGOS.items()})
    # The script imports these names from rl_zoo3.utils when it runs, so it gets the replacements.
    with (
        replaced(sys, "argv", arguments),
        replaced(rl_zoo3.utils, "get_saved_hyperparams", _saved_hyperparams_for_eval),
        replaced(rl_zoo3.utils, "create_test_env", _test_env_with_true_returns),
    ):
        runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
