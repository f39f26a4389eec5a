"""End to end: ``python -m sb3_icopro.train``, then ``enjoy`` on what it saved, then ``-i`` to continue with its labels."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import yaml
from stable_baselines3.common.monitor import load_results
from stable_baselines3.common.results_plotter import window_func
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_icopro import ICoPro
from sb3_icopro.zoo.experiment import CONFIG_DIR

ENV_ID = "sb3_icopro/CartPoleZeroProxy-v1"
RUN_NAME = "sb3_icopro-CartPoleZeroProxy-v1"
# The CartPole entry of zoo_configs/icopro.yml, shrunk to 200-step iterations and a short finetune phase.
SMALL = ["steps_per_iteration:200", "queries_per_iteration:4", "propagation_recent_iterations:5", "finetune_max_epochs:50"]


def run_module(module: str, *args: str, cwd: pathlib.Path) -> str:
    return run_python("-m", module, *args, cwd=cwd)


def run_python(*args: str, cwd: pathlib.Path) -> str:
    environment = {**os.environ, "MPLBACKEND": "Agg"}  # rl-zoo3's plots, without a display
    result = subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=300, check=False, env=environment
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"python {' '.join(args)} failed:\n{output[-4000:]}"
    return output


def train(tmp_path: pathlib.Path, *args: str) -> str:
    common = ["--algo", "icopro", "--env", ENV_ID, "-conf", str(CONFIG_DIR / "icopro.yml"), "-f", "logs"]
    return run_module("sb3_icopro.train", *common, *args, "-params", *SMALL, cwd=tmp_path)


def labels_of(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    labels = ICoPro.load(path).labeled_buffer
    return labels.observations[: len(labels)], labels.actions[: len(labels)]  # type: ignore[index,attr-defined]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("cli")
    train(
        root,
        "-n",
        "600",
        "--seed",
        "0",
        "--eval-freq",
        "300",
        "--eval-episodes",
        "2",
        "--save-freq",
        "400",
        "-tb",
        "tb",
        "--progress",
    )
    return root


def test_train_saves_labels_checkpoints_and_true_reward_logs(trained):
    run = trained / "logs" / "icopro" / f"{RUN_NAME}_1"
    _, actions = labels_of(run / f"{RUN_NAME}.zip")
    assert len(actions) > 0
    # rl-zoo3's CheckpointCallback calls model.save: the checkpoint carries the labels it had (iteration 1's).
    checkpoint = run / "rl_model_400_steps.zip"
    assert "labeled_buffer.npz" in zipfile.ZipFile(checkpoint).namelist()
    assert 0 < len(labels_of(checkpoint)[1]) < len(actions)
    # Evaluations (what best_model.zip and all_plots go by) are true returns, CartPole's episode lengths; proxy: 0.
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["results"].shape == (2, 2) and np.array_equal(evaluations["results"], evaluations["ep_lengths"])
    assert np.array_equal(evaluations["proxy_results"], np.zeros((2, 2)))
    (events,) = (trained / "tb").rglob("events.out.tfevents.*")
    tags = EventAccumulator(str(events)).Reload().Tags()["scalars"]
    assert {"rollout/ep_true_rew_mean", "rollout/ep_rew_mean", "eval/mean_true_reward", "labels/total"} <= set(tags)


# rl-zoo3's plot_train, then the y values of the curves it drew.
PLOT_TRAIN = """
import json, sys
from matplotlib import pyplot as plt
from rl_zoo3.plots.plot_train import plot_train
sys.argv = ["plot_train", *sys.argv[1:]]
plot_train()
print(json.dumps([line.get_ydata().tolist() for line in plt.gca().get_lines()]))
"""


@pytest.mark.slow
def test_rl_zoo3_plots_show_the_true_return(trained, tmp_path):
    """rl-zoo3's own scripts, without flags that pick a key, draw the true return (the proxy is always 0)."""
    run = tmp_path / "logs" / "icopro" / f"{RUN_NAME}_1"
    shutil.copytree(trained / "logs" / "icopro" / f"{RUN_NAME}_1", run)  # this run only
    output = run_python("-c", PLOT_TRAIN, "-a", "icopro", "-e", "CartPoleZeroProxy-v1", "-f", "logs", "-w", "5", cwd=tmp_path)
    (curve,) = json.loads(output.strip().splitlines()[-1])
    episodes = load_results(str(run))  # CartPole's true return is the episode length
    assert np.array_equal(episodes["r"], episodes["l"]) and not episodes["proxy_r"].any()
    _, expected = window_func(np.cumsum(episodes["l"].to_numpy()), episodes["l"].to_numpy(), 5, np.mean)
    assert curve == pytest.approx(expected.tolist()) and min(curve) >= 8

    output = run_module(
        "rl_zoo3.plots.all_plots", "-a", "icopro", "-e", "CartPoleZeroProxy-v1", "-f", "logs", "--no-display", cwd=tmp_path
    )
    (row,) = [line for line in output.splitlines() if line.startswith("|CartPoleZeroProxy-v1")]
    last_evaluation = np.load(run / "evaluations.npz")["results"][-1]
    assert row.split("|")[2].strip() == f"{np.mean(last_evaluation):.0f} +/- 0" and np.mean(last_evaluation) >= 8


def test_enjoy_plays_the_saved_agent(trained):
    output = run_module(
        "sb3_icopro.enjoy", "--algo", "icopro", "--env", ENV_ID, "-f", "logs", "--no-render", "-n", "300", cwd=trained
    )
    assert "True episode return:" in output and "mean true return:" in output


def test_continue_keeps_the_labels_and_adds_more(trained):
    first = trained / "logs" / "icopro" / f"{RUN_NAME}_1" / f"{RUN_NAME}.zip"
    train(trained, "-n", "400", "--seed", "1", "--eval-freq", "-1", "-i", str(first))
    observations, actions = labels_of(first)
    continued_observations, continued_actions = labels_of(trained / "logs" / "icopro" / f"{RUN_NAME}_2" / f"{RUN_NAME}.zip")
    assert len(continued_actions) > len(actions)
    assert np.array_equal(continued_actions[: len(actions)], actions)
    assert np.array_equal(continued_observations[: len(actions)], observations)


@pytest.mark.slow
def test_train_with_subprocess_envs(tmp_path):
    """``--vec-env subproc`` with two envs: queries reach both workers' segments and no worker dies at a query."""
    common = ["--algo", "icopro", "--env", ENV_ID, "-conf", str(CONFIG_DIR / "icopro.yml"), "-f", "logs"]
    run_module(
        "sb3_icopro.train",
        *common,
        "--vec-env",
        "subproc",
        "-n",
        "400",
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "-params",
        *SMALL,
        "n_envs:2",
        cwd=tmp_path,
    )
    model = ICoPro.load(tmp_path / "logs" / "icopro" / f"{RUN_NAME}_1" / f"{RUN_NAME}.zip")
    labels = model.labeled_buffer
    assert model.n_envs == 2 and model.iteration == 2 and len(labels) > 0
    assert set(labels.env_index[: len(labels)].tolist()) == {0, 1}


@pytest.mark.slow
def test_atari_train_and_enjoy_through_the_cli(tmp_path):
    atari = ["--algo", "icopro", "--env", "BoxingNoFrameskip-v4", "-f", "logs"]
    tiny = ["labeler:None", "queries_per_iteration:0", "steps_per_iteration:50", "segment_length:5"]
    tiny += ["propagation_recent_iterations:2", "buffer_size:200", "labeled_buffer_size:10"]
    run_module("sb3_icopro.train", *atari, "-n", "100", "--seed", "0", "--eval-freq", "-1", "-params", *tiny, cwd=tmp_path)
    output = run_module("sb3_icopro.enjoy", *atari, "--no-render", "-n", "100", cwd=tmp_path)
    assert "Stacking 4 frames" in output


def test_enjoy_uses_the_evaluation_wrapper(tmp_path):
    from sb3_icopro.enjoy import _saved_hyperparams_for_eval

    wrapper = [{"sb3_icopro.envs.atari.AtariProxyWrapper": {"terminal_on_life_loss": False}}]
    (tmp_path / "config.yml").write_text(
        yaml.dump({"env_wrapper": ["sb3_icopro.envs.atari.AtariProxyWrapper"], "eval_env_wrapper": wrapper})
    )
    hyperparams, _ = _saved_hyperparams_for_eval(str(tmp_path), test_mode=True)
    assert hyperparams["env_wrapper"] == wrapper and "eval_env_wrapper" not in hyperparams
