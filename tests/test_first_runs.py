"""What a newcomer's first commands do: torch's threads, an evaluation in short runs, one-line set-up errors, the
help's pointer to the package's tasks, progress in the demo (issue 32, items 9 and 10)."""

from __future__ import annotations

import pathlib
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch as th

import sb3_icopro.demo
import sb3_icopro.enjoy
import sb3_icopro.train
from sb3_icopro import ICoPro
from sb3_icopro.cli import flag_given, with_default_threads
from sb3_icopro.zoo.experiment import run_length, run_plan

ENV_ID = "sb3_icopro/CartPoleZeroProxy-v1"
TRAIN = ["--algo", "icopro", "--env", ENV_ID]


class Stop(Exception):
    """Raised by the stand-ins below once they have seen what the entry point set up."""


@pytest.fixture
def torch_threads() -> Iterator[None]:
    """Restore torch's thread count after a test that lets an entry point set it."""
    threads = th.get_num_threads()
    yield
    th.set_num_threads(threads)


@pytest.fixture
def manager_arguments(monkeypatch: pytest.MonkeyPatch, torch_threads: None) -> dict[str, Any]:
    """Stops ``sb3_icopro.train`` where rl-zoo3 builds its experiment manager; records torch's threads then and the
    manager's keyword arguments."""
    seen: dict[str, Any] = {}

    def stand_in(*args: Any, **kwargs: Any) -> None:
        seen.update(kwargs, threads=th.get_num_threads())
        raise Stop

    monkeypatch.setattr(sb3_icopro.train, "ICoProExperimentManager", stand_in)
    return seen


def test_flag_given_reads_argparse_spellings():
    assert flag_given(["--num-threads", "2"], "--num-threads")
    assert flag_given(["--num-threads=2"], "--num-threads")
    assert flag_given(["--num-th", "2"], "--num-threads")
    assert not flag_given(["-n", "2", "--n-timesteps", "3"], "--num-threads")
    assert with_default_threads(["train", "-n", "5"]) == ["train", "-n", "5", "--num-threads", "1"]


@pytest.mark.parametrize(("flags", "threads"), [([], 1), (["--num-threads", "2"], 2)])
def test_train_uses_one_thread_unless_told(manager_arguments, flags, threads):
    th.set_num_threads(3)
    with pytest.raises(Stop):
        sb3_icopro.train.main([*TRAIN, *flags])
    assert manager_arguments["threads"] == threads


def test_train_keeps_torch_default_with_minus_one(manager_arguments):
    th.set_num_threads(3)
    with pytest.raises(Stop):
        sb3_icopro.train.main([*TRAIN, "--num-threads", "-1"])
    assert manager_arguments["threads"] == 3


@pytest.mark.parametrize(("flags", "evaluated"), [([], True), (["--eval-freq", "100"], False)])
def test_train_evaluates_short_runs_unless_given_an_interval(manager_arguments, flags, evaluated):
    with pytest.raises(Stop):
        sb3_icopro.train.main([*TRAIN, *flags])
    assert manager_arguments["evaluate_short_runs"] is evaluated


def test_train_help_points_to_the_package_tasks(capsys):
    with pytest.raises(SystemExit) as stopped:
        sb3_icopro.train.main(["--help"])
    assert stopped.value.code == 0
    assert "python -m sb3_icopro.configs list" in capsys.readouterr().out


def test_a_config_without_a_labeler_ends_with_one_line(tmp_path, torch_threads):
    with pytest.raises(SystemExit) as stopped:
        sb3_icopro.train.main([*TRAIN, "-f", str(tmp_path), "-params", "labeler:None"])
    message = stopped.value.code
    assert isinstance(message, str) and "\n" not in message  # Python prints it to stderr and exits with 1
    assert message.startswith("error: icopro on sb3_icopro/CartPoleZeroProxy-v1 has no labeler")


@pytest.mark.parametrize(("flags", "threads"), [([], 1), (["--num-threads", "2"], 2)])
def test_enjoy_uses_one_thread_unless_told(monkeypatch, tmp_path, torch_threads, flags, threads):
    run = tmp_path / "icopro" / "sb3_icopro-CartPoleZeroProxy-v1_1"
    run.mkdir(parents=True)
    (run / "sb3_icopro-CartPoleZeroProxy-v1.zip").touch()  # rl-zoo3 only checks that the model is there
    seen: list[int] = []

    def stand_in(*args: Any, **kwargs: Any) -> None:
        seen.append(th.get_num_threads())
        raise Stop

    monkeypatch.setattr(sb3_icopro.enjoy, "_saved_hyperparams_for_eval", stand_in)
    th.set_num_threads(3)
    with pytest.raises(Stop):
        sb3_icopro.enjoy.main([*TRAIN, "-f", str(tmp_path), "--no-render", *flags])
    assert seen == [threads]


def test_demo_uses_one_thread_unless_told(monkeypatch, torch_threads):
    seen: list[int] = []

    def stand_in(*args: Any, **kwargs: Any) -> None:
        seen.append(th.get_num_threads())
        raise Stop

    monkeypatch.setattr(sb3_icopro.demo, "ICoPro", stand_in)
    for flags, threads in (([], 1), (["--num-threads", "2"], 2)):
        th.set_num_threads(3)
        with pytest.raises(Stop):
            sb3_icopro.demo.main(flags)
        assert seen[-1] == threads


def test_a_run_says_first_that_it_takes_whole_iterations():
    """Pong with -n 1000 collects a whole 5000-step iteration, then finetunes, before its first train/ log."""
    assert run_length(1000, 5000) == 5000 and run_length(5000, 500) == 5000 and run_length(700, None) == 700
    model = ICoPro("MlpPolicy", ENV_ID, steps_per_iteration=500, queries_per_iteration=3, buffer_size=1000)
    plan = run_plan(model, 1200)
    assert plan is not None and plan.startswith("ICoPro: 3 iteration(s) of 500 env steps, 1500 in all (-n 1200 rounded up")
    assert run_plan(object(), 1200) is None  # type: ignore[arg-type]


def test_demo_shows_progress_of_both_runs(monkeypatch, capsys, torch_threads):
    progress: list[tuple[str, bool]] = []
    for name in ("ICoPro", "DQN"):
        algorithm = getattr(sb3_icopro.demo, name)

        def learn(self: Any, *args: Any, _learn: Any = algorithm.learn, _owner: type = algorithm, **kwargs: Any) -> Any:
            if type(self) is _owner:  # not ICoPro's call of DQN.learn, its parent's
                progress.append((_owner.__name__, kwargs.get("progress_bar", False)))
            return _learn(self, *args, **kwargs)

        monkeypatch.setattr(algorithm, "learn", learn)
    sb3_icopro.demo.main(["--timesteps", "500", "--eval-episodes", "1"])
    assert progress == [("ICoPro", True), ("DQN", True)]
    assert "DQN on the same proxy reward, no labels, 500 env steps:" in capsys.readouterr().out


@pytest.mark.slow
def test_the_readme_train_command_logs_an_evaluation(tmp_path):
    """A run shorter than rl-zoo3's evaluation interval ends with an evaluation (eval/mean_true_reward)."""
    small = ["steps_per_iteration:200", "queries_per_iteration:4", "propagation_recent_iterations:5"]
    command = [sys.executable, "-m", "sb3_icopro.train", *TRAIN, "--seed", "0", "-n", "400", "-f", "logs"]
    result = subprocess.run(
        [*command, "-params", *small, "finetune_max_epochs:20"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    evaluation = result.stdout.split("Eval num_timesteps=400, episode_reward=")[1]
    assert "| eval/" in evaluation and "mean_true_reward" in evaluation  # the table of eval/mean_true_reward
    assert "ICoPro: 2 iteration(s) of 200 env steps, 400 in all;" in result.stdout
    evaluations = np.load(pathlib.Path(tmp_path, "logs", "icopro", "sb3_icopro-CartPoleZeroProxy-v1_1", "evaluations.npz"))
    assert evaluations["timesteps"].tolist() == [400]
