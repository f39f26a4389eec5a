"""``python -m sb3_icopro.train -optimize``: two processes search one optuna study, each trial scored on the true return."""

from __future__ import annotations

import argparse
import subprocess
import sys

import numpy as np
import optuna
import pytest

from sb3_icopro.zoo.experiment import ICoProExperimentManager
from sb3_icopro.zoo.optimize import NET_ARCH

ENV_ID = "sb3_icopro/CartPoleZeroProxy-v1"


@pytest.mark.slow
def test_two_processes_search_one_study_on_the_true_return(tmp_path):
    storage, study_name = f"sqlite:///{tmp_path / 'study.db'}", "cartpole"
    # Created here, so the two processes do not both create its tables at once.
    optuna.create_study(storage=storage, study_name=study_name, direction="maximize")
    processes = []
    for worker in ("a", "b"):
        command = [sys.executable, "-m", "sb3_icopro.train", "--algo", "icopro", "--env", ENV_ID, "-optimize"]
        command += ["--n-trials", "1", "-n", "512", "--eval-episodes", "3", "--no-optim-plots", "--seed", str(ord(worker))]
        command += ["--storage", storage, "--study-name", study_name, "-f", f"logs_{worker}"]
        command += ["--optimization-log-path", f"trials_{worker}", "-params", "finetune_max_epochs:20"]
        processes.append(subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    for process in processes:
        output, _ = process.communicate(timeout=400)
        assert process.returncode == 0, output[-4000:]

    study = optuna.load_study(storage=storage, study_name=study_name)
    trials = study.get_trials(states=[optuna.trial.TrialState.COMPLETE])
    assert len(trials) == 2
    for trial in trials:
        (worker,) = [w for w in "ab" if (tmp_path / f"trials_{w}" / f"trial_{trial.number}").is_dir()]
        evaluation = np.load(tmp_path / f"trials_{worker}" / f"trial_{trial.number}" / "evaluations.npz")
        # The value is the mean true return (CartPole: episode length, at least 8), never the proxy (always 0).
        assert trial.value == np.mean(evaluation["results"][-1]) >= 8
        assert np.array_equal(evaluation["results"], evaluation["ep_lengths"])
        assert not evaluation["proxy_results"].any() and trial.user_attrs["mean_proxy_reward"] == 0.0

    # rl-zoo3 trains with a stored trial's hyperparameters through our converter (--trial-id; it skips trial 0).
    (second,) = [trial for trial in trials if trial.number == 1]
    manager = ICoProExperimentManager(
        argparse.Namespace(), "icopro", ENV_ID, str(tmp_path / "logs"), storage=storage, study_name=study_name, trial_id=1
    )
    hyperparams, _ = manager.read_hyperparameters()
    assert hyperparams["policy_kwargs"] == {"net_arch": NET_ARCH[second.params["net_arch"]]}
    assert hyperparams["steps_per_iteration"] == second.params["steps_per_iteration"]
    assert hyperparams["margin"] == second.params["margin"]
