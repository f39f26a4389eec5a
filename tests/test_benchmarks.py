"""The benchmark harness must not rot: its smoke mode runs every algorithm and writes the documented schema."""

import csv
import importlib.util
import json
import os
import pathlib
import subprocess
import sys
import types

import pytest

from sb3_icopro.benchmark.run import FIELDS
from sb3_icopro.benchmark.variants import ALGORITHM_NAMES
from sb3_icopro.benchmark.variants import ALGORITHMS as ALGOS

BENCHMARKS = pathlib.Path(__file__).resolve().parent.parent / "benchmarks"
STUDIES = BENCHMARKS / "studies"
RUNNER = ("-m", "sb3_icopro.benchmark")


def run(*args: str) -> str:
    result = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


# The smoke runs that the resume, log and plot checks read; the other algorithms run in one process (no process
# per run: most of a smoke run's time is a fresh interpreter importing torch) in the test after.
RESUMED = ("icopro", "dqn", "pvp", "labeler")
CARTPOLE_ALGORITHMS = {name for name in ALGORITHM_NAMES if name not in ALGOS or ALGOS[name].runs_on("cartpole-zero")}


def main_output(module: str, capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """What ``python -m sb3_icopro.benchmark.<module> ARGS`` prints, run in this process (for commands that train
    nothing: no interpreter to start, and no ``torch.set_num_threads`` here)."""
    capsys.readouterr()
    importlib.import_module(f"sb3_icopro.benchmark.{module}").main(list(args))
    return capsys.readouterr().out


def study(name: str) -> types.ModuleType:
    """The study script ``benchmarks/studies/<name>.py``, imported as a module (it is not in a package)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, STUDIES / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.mark.slow
def test_smoke_mode_runs_in_parallel_and_resumes(tmp_path, capsys):
    out = tmp_path / "smoke.csv"
    run(*RUNNER, "--mode", "smoke", "--algos", *RESUMED, "--out", str(out), "--jobs", "2")
    with open(out, newline="") as file:
        reader = csv.DictReader(file)
        assert reader.fieldnames == FIELDS
        rows = list(reader)
    assert {row["algo"] for row in rows} == set(RESUMED)
    assert all(int(row["env_steps"]) > 0 and float(row["wall_seconds"]) >= 0 for row in rows)
    labeled = [row for row in rows if row["algo"] not in ("dqn", "labeler")]
    assert labeled and all(int(row["labels_used"]) > 0 for row in labeled)
    assert {row["env_steps"] for row in rows if row["algo"] == "icopro"} == {"500", "1000"}
    # A second call finds every run finished and leaves the results as they were.
    before = out.read_text()
    assert "0 to run" in main_output("run", capsys, "--mode", "smoke", "--algos", *RESUMED, "--out", str(out))
    assert out.read_text() == before

    # Each trained run leaves its SB3 CSV log, one row per iteration with the diagnostics (DQN: none).
    icopro_log = tmp_path / "logs" / "smoke" / "cartpole-zero_icopro_expert_200_0" / "progress.csv"
    with open(icopro_log, newline="") as file:
        log_rows = [row for row in csv.DictReader(file) if row["train/iteration"]]
    assert [row["train/iteration"] for row in log_rows] == ["1", "2"]
    assert all(0 <= float(row["diagnostics/propagation_agreement"]) <= 1 for row in log_rows)
    assert (tmp_path / "logs" / "smoke" / "cartpole-zero_dqn_expert_200_0" / "progress.csv").exists()

    figures = tmp_path / "figures"
    table = main_output("plot", capsys, str(out), "--out", str(figures), "--table", "--diagnostics")
    assert (figures / "benchmark_cartpole-zero.png").stat().st_size > 10_000
    assert (figures / "diagnostics_cartpole-zero.png").stat().st_size > 10_000
    assert (figures / "greedy_actions_cartpole-zero.png").stat().st_size > 10_000
    assert all(f"| {name}" in table for name in ("icopro (expert)", "dqn", "pvp (expert)", "labeler (expert)"))
    assert "| cartpole-zero | icopro (expert) | 2 |" in table  # the diagnostics table, at the last iteration


@pytest.mark.slow
def test_smoke_mode_runs_every_algorithm(tmp_path, capsys):
    """Every other algorithm of the discrete task (the default ``--algos`` but those of the test above)."""
    out = tmp_path / "smoke.csv"
    others = sorted(CARTPOLE_ALGORITHMS - set(RESUMED))
    assert len(others) > 10
    run(*RUNNER, "--mode", "smoke", "--algos", *others, "--out", str(out), "--jobs", "1")
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert {row["algo"] for row in rows} == set(others)
    assert all(sorted(row["env_steps"] for row in rows if row["algo"] == algo) == ["1000", "500"] for algo in others)
    assert all(int(row["labels_used"]) > 0 for row in rows if ALGOS[row["algo"]].uses_labels)
    # With no --algos the smoke matrix is every algorithm (and the labeler's policy) that runs on the task.
    printed = main_output("run", capsys, "--mode", "smoke", "--commands")
    assert {line.split("/")[1] for line in printed.splitlines() if line.startswith("# ")} == CARTPOLE_ALGORITHMS


@pytest.mark.slow
def test_smoke_mode_runs_every_continuous_algorithm(tmp_path, capsys):
    """The continuous task's smoke runs (ICoProSAC, labels only, PVP-TD3, SAC on the proxy, the labeler's policy):
    SAC's 400 steps, one whole 1,000-step iteration for the others; the labels are action vectors. (ICoProSAC's
    probe variants, ``icopro-sac-*``, differ only in arguments, which the cells snapshot test builds.)"""
    out = tmp_path / "smoke.csv"
    algos = ["icopro-sac", "labels-only-sac", "pvp-td3", "sac", "labeler"]
    run(*RUNNER, "--mode", "smoke", "--tasks", "pendulum-spin", "--algos", *algos, "--out", str(out))
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert {row["algo"] for row in rows} == set(algos)
    continuous = {name for name in ALGOS if ALGOS[name].runs_on("pendulum-spin")}
    assert {name for name in continuous if not name.startswith("icopro-sac-")} == set(algos) - {"labeler"}
    steps = {algo: [row["env_steps"] for row in rows if row["algo"] == algo] for algo in ("icopro-sac", "sac", "labeler")}
    assert steps == {"icopro-sac": ["1000"], "sac": ["200", "400"], "labeler": ["200", "400"]}
    labeled = [row for row in rows if row["algo"] in ("icopro-sac", "labels-only-sac", "pvp-td3")]
    assert all(int(row["labels_used"]) > 0 for row in labeled)
    assert all(-16.3 * 200 <= float(row["true_return"]) <= 0 for row in rows)  # Pendulum's own reward
    # The expert balances from where it starts (episode 0 of the evaluation env).
    assert max(float(row["true_return"]) for row in rows if row["algo"] == "labeler") > -300
    table = main_output("plot", capsys, str(out), "--out", str(tmp_path / "figures"), "--table")
    assert "| icopro-sac (expert)" in table and "| sac" in table


def test_interrupted_run_is_made_again(tmp_path):
    out = tmp_path / "partial.csv"
    header = ",".join(FIELDS)
    # A run that stopped after its first evaluation (the smoke task ends at 1000 steps).
    partial = "cartpole-zero,pvp,expert,200,0,500,10,10,9.5,0.5,0.0,1.0,300.0,abc"
    out.write_text(f"{header}\n{partial}\n")
    stdout = run(*RUNNER, "--mode", "smoke", "--algos", "pvp", "--out", str(out), "--jobs", "1")
    assert "1 to run" in stdout
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [row["env_steps"] for row in rows] == ["500", "1000"] and rows[0]["commit"] != "abc"


@pytest.mark.slow
def test_cost_benchmark_reports_ratios(tmp_path):
    out = tmp_path / "cost.json"
    run(
        str(BENCHMARKS / "cost.py"),
        "--task",
        "cartpole-zero",
        "--iterations",
        "1",
        "--gradient-steps",
        "20",
        "--out",
        str(out),
    )
    report = json.loads(out.read_text())
    assert report["commit"] and report["commit"] != "unknown"
    assert report["dqn"]["gradient_steps"] == report["icopro"]["gradient_steps"] == 20
    assert report["dqn"]["features_extractor"] == report["icopro"]["features_extractor"] == "FlattenExtractor"
    assert set(report["icopro"]["phase_seconds"]) == {
        "query_labels",
        "finetune_phase",
        "sync_target_network",
        "propagation_phase",
    }
    assert report["ratio_icopro_over_dqn"]["seconds_per_gradient_step"] > 0


def test_every_task_env_and_labeler_work_together():
    """Each task's training env gives its labeler what it needs (e.g. the RAM of Atari games) to act on its steps."""
    import numpy as np

    from sb3_icopro.benchmark.tasks import TASKS

    for name, task in TASKS.items():
        env = task.make_env(0, True)
        expert = task.make_expert("labeler")
        observations = env.reset()
        for _ in range(6):
            observations, _, _, infos = env.step(np.array([env.action_space.sample()]))
        actions, _ = expert.predict(observations, infos=infos)
        if task.continuous:  # one observation may come back as one action, not a batch of one (highway's)
            actions = actions.reshape(-1, *env.action_space.shape)
            assert len(actions) == 1 and env.action_space.contains(actions[0]), name
        else:
            actions = np.atleast_1d(actions)
            assert actions.shape == (1,) and 0 <= int(actions[0]) < env.action_space.n, name
        env.close()


def test_label_fit_reports_each_finetune_setting(tmp_path):
    out = tmp_path / "fit.json"
    run(str(STUDIES / "label_fit.py"), "--task", "cartpole-zero", "--iterations", "2", "--epochs", "5", "--out", str(out))
    report = json.loads(out.read_text())
    assert report["labels"] == sum(report["correction_actions"]) + sum(report["all_good_actions"]) > 0
    settings = {(fit["finetune_learning_rate"], fit["correction_share"]) for fit in report["fits"]}
    assert settings == {(1e-4, None), (1e-4, 0.5), (1e-3, None), (1e-3, 0.5)}
    assert all(0.0 <= fit["agreement"] <= 1.0 for fit in report["fits"])


def test_memory_benchmark_measures_the_buffers_on_pong(tmp_path):
    out = tmp_path / "memory.json"
    run(str(BENCHMARKS / "memory.py"), "--capacity", "300", "--steps", "400", "--out", str(out))
    report = json.loads(out.read_text())
    buffers = report["buffers"]
    assert report["observation_shape"] == [4, 84, 84] and report["frame_stack_samples_equal_sb3_nstep"] is True
    assert buffers["sb3_nstep"]["bytes_per_transition"] > 2 * 4 * 84 * 84  # observation and next observation
    assert 4 * 84 * 84 < buffers["sb3_optimize_memory_usage"]["bytes_per_transition"] < 2 * 4 * 84 * 84
    assert 84 * 84 < buffers["frame_stack"]["bytes_per_transition"] < 8000
    assert report["paper_config"]["propagated_transitions"] == 320_000
    assert report["paper_config"]["config_buffer_size"] >= report["paper_config"]["buffer_size_needed"] == 320_001
    assert report["projected_gb"]["frame_stack"] < report["projected_gb"]["sb3_nstep"] / 7


@pytest.mark.slow
def test_gpu_script_runs_on_a_cpu_with_a_tiny_budget(tmp_path):
    """benchmarks/gpu.sh without its set-up, a budget of seconds and tiny iterations: the report it writes."""
    out = tmp_path / "gpu.json"
    sizes = ["steps_per_iteration=100", "segment_length=10", "queries_per_iteration=2", "propagation_recent_iterations=2"]
    sizes += ["buffer_size=1000", "labeled_buffer_size=500", "learning_starts=50", "icopro.finetune_max_epochs=2"]
    env = {**os.environ, "GPU_SKIP_SETUP": "1", "PYTHON": sys.executable, "GPU_BUDGET_SECONDS": "2", "GPU_OUT": str(out)}
    result = subprocess.run(
        ["bash", str(BENCHMARKS / "gpu.sh"), "--device", "cpu", "--eval-episodes", "1", "--set", *sizes],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(out.read_text())
    for algo in ("icopro", "dqn"):
        measured = report[algo]
        assert measured["replay_buffer"] == "FrameStackReplayBuffer" and measured["features_extractor"] == "NatureCNN"
        assert measured["env_steps"] > 0 and measured["env_steps_per_second"] > 0 and measured["training_seconds"] >= 2
        assert len(measured["true_return_greedy"]) == 1 and -21 <= measured["true_return_greedy"][0] <= 21
    assert report["icopro"]["iterations"] >= 1 and report["icopro"]["gradient_steps"] > 0
    assert report["icopro"]["hyperparameters"]["steps_per_iteration"] == 100
    assert report["dqn"]["hyperparameters"]["learning_starts"] == 50


def _synthetic_rows() -> list[dict[str, object]]:
    """CartPole-like runs: the labeler scores 500 (target 450); icopro reaches it at 300 labels (seed 0) and 400
    (seed 1), icopro-uncertainty at 100 and 200, icopro-novelty never (its last row: 350 labels)."""
    curves = {
        ("icopro", 0): [(1000, 100, 50.0), (2000, 300, 460.0), (3000, 400, 500.0)],
        ("icopro", 1): [(1000, 100, 60.0), (2000, 300, 300.0), (3000, 400, 480.0)],
        ("icopro-uncertainty", 0): [(1000, 100, 470.0), (2000, 300, 490.0), (3000, 400, 500.0)],
        ("icopro-uncertainty", 1): [(1000, 100, 200.0), (2000, 200, 455.0), (3000, 300, 500.0)],
        ("icopro-novelty", 0): [(1000, 100, 50.0), (2000, 200, 100.0), (3000, 350, 200.0)],
        ("icopro-novelty", 1): [(1000, 100, 50.0), (2000, 200, 100.0), (3000, 350, 449.9)],
        ("labeler", 0): [(1000, 0, 500.0), (2000, 0, 500.0), (3000, 0, 500.0)],
        ("dqn", 0): [(1000, 0, 10.0), (2000, 0, 20.0), (3000, 0, 500.0)],
    }
    rows = []
    for (algo, seed), points in curves.items():
        for env_steps, labels, true_return in points:
            values = dict(task="cartpole-zero", algo=algo, labeler="expert", budget=500, seed=seed, env_steps=env_steps)
            values.update(labels_used=labels, corrections=labels // 2, true_return=true_return, true_return_std=1.0)
            values.update(proxy_return=0.0, wall_seconds=1.0, peak_memory_mb=300.0, commit="abc")
            rows.append(values)
    return rows


def test_labels_to_target_on_a_synthetic_csv(tmp_path):
    from sb3_icopro.benchmark import labels_to_target as ltt

    out = tmp_path / "selection.csv"
    with open(out, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(_synthetic_rows())
    frame = ltt.load([out])
    scores = ltt.reference_scores(frame, {})
    assert scores.to_dict("records") == [
        {"task": "cartpole-zero", "labeler": "expert", "score": 500.0, "source": "expert labeler rows"}
    ]
    runs = ltt.labels_to_target(frame, scores).set_index(["algo", "seed"])
    assert set(runs.index.get_level_values("algo")) == {"icopro", "icopro-uncertainty", "icopro-novelty"}
    assert runs.loc[("icopro", 0), "labels_to_target"] == 300 and runs.loc[("icopro", 1), "labels_to_target"] == 400
    assert runs.loc[("icopro-uncertainty", 0), "steps_to_target"] == 1000
    assert not runs.loc[("icopro-novelty", 1), "reached"] and runs.loc[("icopro-novelty", 1), "labels_bound"] == 350
    table = ltt.summary(ltt.labels_to_target(frame, scores)).set_index("algo")
    assert table.loc["icopro-uncertainty", "saving"] == 1 - 150 / 350 and table.loc["icopro-uncertainty", "saving_exact"]
    assert table.loc["icopro-uncertainty", "return_not_lower"] and not table.loc["icopro-novelty", "return_not_lower"]
    assert table.loc["icopro-novelty", "censored"] and not table.loc["icopro-novelty", "saving_exact"]

    # With a target the expert's JSON score sets (no labeler rows), and through the command line.
    assert ltt.reference_scores(frame[frame["algo"] != "labeler"], {"cartpole-zero": 400.0})["score"].tolist() == [400.0]
    figures = tmp_path / "figures"
    runs = tmp_path / "r.csv"
    text = run("-m", "sb3_icopro.benchmark.labels_to_target", str(out), "--table", "--out", str(figures), "--runs", str(runs))
    assert (figures / "labels_to_target_cartpole-zero.png").stat().st_size > 10_000
    assert "Target: 90% of 500.0 (expert labeler rows) = 450.0." in text
    assert "| icopro-uncertainty | 2/2 | 150 +- " in text and "| +57% | 500.0 +- 0.0 | 2 |" in text
    assert "| icopro-novelty | 0/2 | >= 350 +- 0 | +0% (censored) |" in text
    assert "- icopro-uncertainty (expert): does not meet the goal: >= 30% fewer labels than icopro without a lower " in text
    assert "on 1 of 1 tasks: cartpole-zero" in text
    assert len(list(csv.DictReader((tmp_path / "r.csv").read_text().splitlines()))) == 6


def test_labels_to_target_sets_targets_below_negative_scores():
    """Pendulum's returns are negative: 90% of the expert's -162 is -146, above the expert; the target is below."""
    from sb3_icopro.benchmark import labels_to_target as ltt

    assert ltt.target_of(500.0, 0.9) == 450.0
    assert ltt.target_of(-162.0, 0.9) == pytest.approx(-178.2)
    assert ltt.target_share(500.0, 0.9) == "90% of"
    assert ltt.target_share(-162.0, 0.9) == "10% of its size below"


def test_the_oracle_labeler_is_the_committed_dqn_and_exists_only_where_one_was_trained():
    import gymnasium as gym
    from stable_baselines3 import DQN

    from sb3_icopro.benchmark.run import labeler_policy
    from sb3_icopro.benchmark.spec import RunSpec, matrix
    from sb3_icopro.benchmark.tasks import ORACLE_CHECKPOINTS, TASKS, labeler_spec, make_labeler
    from sb3_icopro.labelers import OracleLabeler

    task = TASKS["highway-fast-20k"]
    assert ORACLE_CHECKPOINTS[task.name].exists()
    oracle = make_labeler(task, ALGOS["icopro"], "oracle", gym.spaces.Discrete(5), seed=0)
    assert isinstance(oracle, OracleLabeler) and isinstance(oracle.model, DQN)
    assert (oracle.correct_by, oracle.corrections_per_segment) == ("q_diff", 1)
    # Its own policy plays the DQN's greedy action.
    env = task.make_env(0, False)
    observations = env.reset()
    policy = labeler_policy(RunSpec(task.name, "labeler", "oracle", 1000, 0, "full"), env.action_space)
    expected = oracle.model.predict(observations[0], deterministic=True)[0]
    assert policy.act(observations, {}) == int(expected)
    env.close()
    with pytest.raises(ValueError, match="No 'oracle' labeler on task 'cartpole-zero'"):
        labeler_spec(TASKS["cartpole-zero"], ALGOS["icopro"], "oracle", gym.spaces.Discrete(2), seed=0)
    specs = matrix("full", ["cartpole-zero", "highway-fast-20k"], ["icopro", "labeler"], ["expert", "oracle"], [1000], [0])
    assert {(spec.task, spec.labeler) for spec in specs} == {
        ("cartpole-zero", "expert"),
        ("highway-fast-20k", "expert"),
        ("highway-fast-20k", "oracle"),
    }


def test_the_continuous_oracle_is_the_committed_sac_correcting_beyond_the_experts_tolerance():
    import gymnasium as gym
    import numpy as np
    from stable_baselines3 import SAC

    from sb3_icopro.benchmark.run import labeler_policy
    from sb3_icopro.benchmark.spec import RunSpec
    from sb3_icopro.benchmark.tasks import ORACLE_CHECKPOINTS, TASKS, make_labeler
    from sb3_icopro.labelers import OracleLabeler

    task = TASKS["highway-continuous"]
    assert ORACLE_CHECKPOINTS[task.name].exists()
    box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    oracle = make_labeler(task, ALGOS["icopro-sac"], "oracle", box, seed=0)
    assert isinstance(oracle, OracleLabeler) and isinstance(oracle.model, SAC)
    assert oracle.corrections_per_segment is None  # every disagreement, as the task's expert labels
    np.testing.assert_allclose(oracle.tolerance, [0.3, 0.1])  # the scripted expert's own tolerance
    env = task.make_env(0, False)
    observations = env.reset()
    policy = labeler_policy(RunSpec(task.name, "labeler", "oracle", 1000, 0, "full"), env.action_space)
    expected = oracle.model.predict(observations[0], deterministic=True)[0]
    np.testing.assert_allclose(policy.act(observations, {}), expected, atol=1e-6)
    env.close()


def test_selection_variants_are_icopro_with_a_uniform_share():
    from sb3_icopro.benchmark.variants import ALGORITHMS as ALGOS
    from sb3_icopro.benchmark.variants import SELECTION_VARIANTS
    from sb3_icopro.common.query_selection import MixtureSelector, make_selector

    names = ["icopro-uncertainty", "icopro-disagreement", "icopro-td-error", "icopro-novelty"]
    assert list(SELECTION_VARIANTS) == ["uncertainty", "disagreement", "td_error", "novelty"]
    for name, selector_name in zip(names, SELECTION_VARIANTS, strict=True):
        for variant in (name, name.replace("icopro-", "icopro-sac-ent-0.1-")):  # and ICoProSAC's, on Pendulum's setting
            selection = make_selector(ALGOS[variant].kwargs["query_selection"])
            assert isinstance(selection, MixtureSelector) and selection.uniform_share == 0.25
            assert selection.selector.name == selector_name
        assert ALGOS[name.replace("icopro-", "icopro-sac-ent-0.1-")].kwargs["ent_coef"] == "auto_0.1"


@pytest.mark.slow
def test_every_cell_builds_what_the_snapshot_says():
    """Each task x algorithm x labeler builds the model, env, labeler and evaluation of tests/data/benchmark_cells.json
    (written at commit 7875b37, before the settings moved to zoo_configs/), so the results in docs/results.md stay
    reproducible; after a deliberate change, rewrite it with ``python -m sb3_icopro.benchmark.cells --out
    tests/data/benchmark_cells.json`` and say why in the commit. In a process of its own: importing rl-zoo3, as other
    tests do, replaces gymnasium's TimeLimit, which the benchmark's envs never had."""
    snapshot = pathlib.Path(__file__).parent / "data" / "benchmark_cells.json"
    assert len(json.loads(snapshot.read_text())["cells"]) == 874
    assert "all 874 cells as in" in run("-m", "sb3_icopro.benchmark.cells", "--check", str(snapshot))


# ------------------------------------------------------------------------- the same runs through the command line
def _zoo_manager(command: list[str], log_folder: pathlib.Path):
    """rl-zoo3's experiment manager as ``python -m sb3_icopro.train`` sets it up from ``command`` (the benchmark's
    train_command), with the hyperparameters read and preprocessed."""
    import argparse

    from rl_zoo3.utils import StoreDict

    from sb3_icopro.zoo.experiment import ICoProExperimentManager

    parser = argparse.ArgumentParser()
    for flag in ("--algo", "--env", "-conf"):
        parser.add_argument(flag)
    for flag in ("--seed", "--num-threads", "-n", "--eval-freq", "--eval-episodes"):
        parser.add_argument(flag, type=int, default=-1 if flag == "-n" else 0)
    parser.add_argument("-params", nargs="+", action=StoreDict, default=None)
    assert command[:3] == ["python", "-m", "sb3_icopro.train"]
    args = parser.parse_args(command[3:])
    manager = ICoProExperimentManager(
        args,
        args.algo,
        args.env,
        str(log_folder),
        n_timesteps=args.n,
        eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes,
        hyperparams=args.params,
        config=str(BENCHMARKS.parent / args.conf),
        seed=args.seed,
        verbose=0,
    )
    hyperparams, _ = manager.read_hyperparameters()
    model_kwargs, manager.env_wrapper, _, manager.vec_env_wrapper = manager._preprocess_hyperparams(hyperparams)
    if "noise_type" in model_kwargs:  # TD3's action noise, which rl-zoo3 builds with the env
        env = manager.create_envs(1, no_log=True)
        model_kwargs = manager._preprocess_action_noise(model_kwargs, {}, env)
        env.close()
    return manager, model_kwargs


def _comparable(cls, policy, kwargs: dict) -> dict:
    """What the model is built with, with rl-zoo3's constant learning-rate schedules as their value and the policy
    resolved from its alias; printing (verbose) aside."""
    from sb3_icopro.benchmark import cells

    if isinstance(policy, str):
        policy = cls.policy_aliases[policy]
    kwargs = {key: value for key, value in kwargs.items() if key != "verbose"}
    if callable(kwargs.get("learning_rate")):
        kwargs["learning_rate"] = kwargs["learning_rate"](1.0)
    return {"policy": cells.describe(policy), **cells.constructor_arguments(cls, kwargs)}


def _rollout(venv) -> str:
    """The digest of a seeded rollout (sb3_icopro.benchmark.cells); rl-zoo3's VecTransposeImage is left out, which
    the benchmark's model adds itself."""
    from stable_baselines3.common.vec_env import VecTransposeImage

    from sb3_icopro.benchmark import cells

    return cells.describe_env(venv.venv if isinstance(venv, VecTransposeImage) else venv)["rollout_sha256"]


TASK_NAMES = ["cartpole-zero", "highway-fast", "highway-fast-20k", "pong", "freeway", "pendulum-spin", "highway-continuous"]


@pytest.mark.slow
@pytest.mark.parametrize("task_name", TASK_NAMES)
def test_the_train_command_builds_what_the_benchmark_builds(task_name, tmp_path):
    """For every trained cell of the task, ``--commands``' command line makes rl-zoo3 build the model of the
    benchmark's run (class, policy, every constructor argument, the labeler), for the same env steps, on the same
    training and evaluation envs (the same seeded rollouts)."""
    from sb3_icopro.benchmark import run as harness
    from sb3_icopro.benchmark.commands import train_command
    from sb3_icopro.benchmark.tasks import LABELERS, TASKS, labeler_runs_on

    task = TASKS[task_name]
    env = task.make_env(0, False)
    action_space = env.action_space
    env.close()
    for algo_name in (name for name, algo in ALGOS.items() if algo.runs_on(task_name)):
        for labeler in (name for name in LABELERS if labeler_runs_on(name, task_name)):
            spec = harness.RunSpec(task_name, algo_name, labeler, 700, 1, "full")
            cls, policy, kwargs = harness.model_arguments(spec, action_space)
            command = train_command(spec, action_space)
            assert command is not None
            manager, zoo_kwargs = _zoo_manager(command, tmp_path)
            zoo_policy = zoo_kwargs.pop("policy")
            expected = _comparable(cls, policy, kwargs)
            assert _comparable(cls, zoo_policy, {**zoo_kwargs, "seed": manager.seed}) == expected, command
            assert manager.n_timesteps == task.timesteps["full"]
    for training in (True, False):
        zoo_env = manager.create_envs(1, eval_env=not training, no_log=True)
        assert _rollout(zoo_env) == _rollout(task.make_env(manager.seed, training)), (task_name, training)
    assert train_command(harness.RunSpec(task_name, "labeler", "expert", 700, 1, "full"), action_space) is None


@pytest.mark.slow
def test_the_train_command_trains_the_benchmarks_network(tmp_path, capsys):
    """One cheap cell end to end: ``python -m sb3_icopro.train`` with the command ``--commands`` prints for
    it (cartpole-zero, icopro, expert, smoke mode: 1,000 steps) trains the benchmark's network, bit for bit, and
    collects the same labels."""
    import numpy as np
    import torch as th

    from sb3_icopro import ICoPro

    printed = main_output("run", capsys, "--mode", "smoke", "--algos", "icopro", "--commands")
    (line,) = [line for line in printed.splitlines() if line.startswith("python -m sb3_icopro.train")]
    assert "--env sb3_icopro/BenchmarkCartPoleZero-v1" in line and "-n 1000" in line and "max_labels:200" in line
    command = line.split()
    command[command.index("-conf") + 1] = str(BENCHMARKS.parent / command[command.index("-conf") + 1])  # from tmp_path
    run("-m", "sb3_icopro.train", *command[3:], "-f", str(tmp_path / "logs"))
    (cli_model,) = (tmp_path / "logs" / "icopro").glob("*/sb3_icopro-BenchmarkCartPoleZero-v1.zip")

    # The benchmark's run, as its runner builds it, in a process of its own (one torch thread, as the runner sets).
    bench_model = tmp_path / "bench.zip"
    script = (
        "import sys, torch; torch.set_num_threads(1); import gymnasium as gym; from sb3_icopro.benchmark import run; "
        "spec = run.RunSpec('cartpole-zero', 'icopro', 'expert', 200, 0, 'smoke'); "
        "cls, policy, kwargs = run.model_arguments(spec, gym.spaces.Discrete(2)); "
        "model = cls(policy, run.TASKS['cartpole-zero'].make_env(0, True), **kwargs); "
        "model.learn(run.TASKS['cartpole-zero'].timesteps['smoke']); model.save(sys.argv[1])"
    )
    run("-c", script, str(bench_model))

    ours, theirs = ICoPro.load(bench_model), ICoPro.load(cli_model)
    assert ours.num_timesteps == theirs.num_timesteps == 1000 and ours.iteration == theirs.iteration == 2
    for name in ("steps_per_iteration", "segment_length", "queries_per_iteration", "propagation_recent_iterations"):
        assert getattr(ours, name) == getattr(theirs, name)
    for name in ("n_steps", "buffer_size", "labeled_buffer_size", "max_labels", "finetune_max_epochs", "batch_size"):
        assert getattr(ours, name) == getattr(theirs, name)
    assert ours.lr_schedule(1.0) == theirs.lr_schedule(1.0)
    for (key, tensor), (other_key, other) in zip(
        ours.q_net.state_dict().items(), theirs.q_net.state_dict().items(), strict=True
    ):
        assert key == other_key and th.equal(tensor, other), key
    n = len(ours.labeled_buffer)
    assert n == len(theirs.labeled_buffer) > 0
    for field in ("observations", "actions", "is_correction"):
        assert np.array_equal(getattr(ours.labeled_buffer, field)[:n], getattr(theirs.labeled_buffer, field)[:n])


def test_the_documented_train_commands_are_those_of_benchmark_runs():
    """Each ``python -m sb3_icopro.train`` command beside a table of docs/results.md (and in docs/zoo.md) is what
    ``--commands`` prints for a run of the benchmark, so the docs cannot drift from the configs."""
    import itertools
    import re
    import shlex

    from sb3_icopro.benchmark import run as harness
    from sb3_icopro.benchmark.commands import train_command
    from sb3_icopro.benchmark.tasks import LABELERS, TASKS, labeler_runs_on

    docs = BENCHMARKS.parent / "docs"
    documented = []
    for page in ("results.md", "zoo.md"):
        text = re.sub(r"\\\n\s*", "", (docs / page).read_text())  # continuation lines joined
        for line in text.splitlines():
            if re.match(r"^(\.venv/bin/)?python -m sb3_icopro\.train .*--env sb3_icopro/Benchmark", line):
                tokens = shlex.split(line.split("  #")[0])
                documented.append(["python", *tokens[1:]])
    assert len(documented) >= 8
    commands = set()
    for task_name, task in TASKS.items():
        env = task.make_env(0, False)
        action_space = env.action_space
        env.close()
        budgets = {task.entry()["max_labels"], 500, 1000}
        algos = [name for name, algo in ALGOS.items() if algo.runs_on(task_name)]
        labelers = [name for name in LABELERS if labeler_runs_on(name, task_name)]
        for mode, algo, labeler, budget in itertools.product(("full", "long"), algos, labelers, budgets):
            command = train_command(harness.RunSpec(task_name, algo, labeler, budget, 0, mode), action_space)
            commands.add(shlex.join(command or []))
    for command in documented:
        assert shlex.join(command) in commands, shlex.join(command)


def test_finetune_fit_reports_each_label_loss_per_iteration(tmp_path):
    out = tmp_path / "fit.json"
    run(
        str(STUDIES / "finetune_fit.py"),
        "--steps",
        "1000",
        "--budget",
        "30",
        "--finetune-max-epochs",
        "20",
        "--out",
        str(out),
    )
    result = json.loads(out.read_text())
    for space in ("squashed", "unsquashed"):
        (iteration,) = result[space]
        assert iteration["env_steps"] == 1000 and iteration["labels"] > 0
        assert 0.0 <= iteration["finetune_accuracy"] <= 1.0 and 1 <= iteration["finetune_epochs"] <= 20


@pytest.mark.slow
def test_bc_ceiling_fits_each_variant_and_scale(tmp_path):
    out = tmp_path / "bc.json"
    run(
        str(STUDIES / "bc_ceiling.py"), "--task", "cartpole-zero", "--labels", "20", "--held-out", "30",
        "--episodes", "1", "--observations", "raw", "standardized", "--variant", "wide-margin", '{"margin": 2.0}',
        "--out", str(out),
    )  # fmt: skip
    report = json.loads(out.read_text())
    fits = report["fits"]
    assert [(fit["variant"], fit["observations"], fit["labels"]) for fit in fits] == [
        (variant, scale, labels)
        for variant in ("default", "wide-margin")
        for scale in ("raw", "standardized")
        for labels in (20,)
    ]
    assert fits[-1]["overrides"] == {"margin": 2.0} and fits[0]["overrides"] == {}
    for fit in fits:
        assert 0.0 <= fit["held_out_accuracy"]["all"] <= 1.0 and fit["train_accuracy"]["all"] >= 0.9
        assert fit["true_return"] > 0


@pytest.mark.slow
def test_bc_ceiling_fits_box_actions_within_the_label_tolerance(tmp_path):
    out = tmp_path / "bc.json"
    run(
        str(STUDIES / "bc_ceiling.py"), "--task", "pendulum-spin", "--labels", "20", "--held-out", "30",
        "--episodes", "1", "--expert-dimensions", "0", "--out", str(out),
    )  # fmt: skip
    report = json.loads(out.read_text())
    assert len(report["expert_action_mean"]) == len(report["expert_action_std"]) == 1  # Pendulum's one torque
    (fit,) = report["fits"]
    assert fit["labels"] == 20 and fit["train_accuracy"]["all"] >= 0.8  # 20 labels, most fitted within tolerance
    for accuracy in (fit["train_accuracy"], fit["held_out_accuracy"]):
        assert 0.0 <= accuracy["all"] <= 1.0 and 0.0 <= accuracy["mean_distance"] <= 1.0
        (torque_distance,) = accuracy["mean_distance_per_dimension"]  # one dimension: the same mean as in all
        assert torque_distance == pytest.approx(accuracy["mean_distance"], abs=2e-4)
    assert "held_out_crash_choices" not in fit  # the continuous expert has no action values
    assert -2000.0 < fit["true_return"] <= 0.0  # Pendulum's true reward is never positive
    # the expert's torque in the fit's one dimension: the expert itself, the report's expert_true_return
    assert fit["true_return_expert_0"] == pytest.approx(report["expert_true_return"], abs=1e-3)


def test_bc_ceiling_labelled_rollout_follows_the_policy_and_labels_with_the_expert():
    """The states are those the given policy reaches; each label is the expert's action there (DAgger's labels)."""
    import numpy as np

    from sb3_icopro.benchmark.tasks import TASKS

    bc_ceiling = study("bc_ceiling")
    expert_action, expert_states, labelled_rollout = (
        bc_ceiling.expert_action,
        bc_ceiling.expert_states,
        bc_ceiling.labelled_rollout,
    )

    task = TASKS["pendulum-spin"]
    expert = task.make_expert("policy")
    zero = np.zeros(1, dtype=np.float32)
    states, labels, _, (obs, _) = labelled_rollout(task, expert, task.make_env(0, True), lambda o, i, label: zero, 12)
    replay = task.make_env(0, True)
    expected = [replay.reset()[0]] + [replay.step(np.array([zero]))[0][0] for _ in range(12)]
    np.testing.assert_allclose(states, np.stack(expected[:12]), atol=1e-6)
    np.testing.assert_allclose(obs[0], expected[12], atol=1e-6)  # where the rollout stopped, to go on from
    for state, label in zip(states, labels, strict=True):
        np.testing.assert_allclose(label, expert_action(task, expert, state, {}), atol=1e-6)
    assert np.abs(labels).max() > 0.1  # the expert does not hold the zero torque the states were reached by
    # DART's noise changes the states the expert is shown, not what it answers there
    plain, _, _ = expert_states("pendulum-spin", 0, 30)
    noisy, noisy_labels, _ = expert_states("pendulum-spin", 0, 30, action_noise=0.5)
    assert not np.allclose(plain, noisy)
    for state, label in zip(noisy, noisy_labels, strict=True):
        np.testing.assert_allclose(label, expert_action(task, expert, state, {}), atol=1e-6)
    with pytest.raises(ValueError, match="Box action space"):
        expert_states("cartpole-zero", 0, 5, action_noise=0.1)


def test_bc_ceiling_dagger_fit_reports_its_own_states():
    bc_ceiling = study("bc_ceiling")
    episode_end_summary, expert_states, fit_and_score = (
        bc_ceiling.episode_end_summary,
        bc_ceiling.expert_states,
        bc_ceiling.fit_and_score,
    )

    observations, actions, _ = expert_states("pendulum-spin", 0, 20)
    fit = fit_and_score("pendulum-spin", 0, observations, actions, 1, overrides={"finetune_max_epochs": 30}, dagger_rounds=1)
    assert fit["labels"] == 20 and fit["dagger_rounds"] == 1 and len(fit["dagger_rollout_returns"]) == 1
    assert fit["episode_length"] == 200  # Pendulum ends at its time limit only
    own = fit["own_states_accuracy"]
    assert 0.0 <= own["all"] <= 1.0 and 0.0 <= own["mean_distance"] <= 1.0
    assert "own_states_steering_law" not in fit  # only the highway expert says what its steering responds to
    with pytest.raises(ValueError, match="dagger_rounds"):
        fit_and_score("pendulum-spin", 0, observations, actions, 1, dagger_rounds=20)
    ends = [
        {"length": 10, "info": {"crashed": True, "rewards": {"on_road_reward": 1.0}}},
        {"length": 20, "info": {"crashed": False, "rewards": {"on_road_reward": 0.0}}},
        {"length": 150, "info": {"crashed": False, "rewards": {"on_road_reward": 1.0}}},
    ]
    assert episode_end_summary(ends) == {"episode_length": 60.0, "episodes_crashed": 1, "episodes_off_road": 1}
    assert episode_end_summary([{"length": 5, "info": {}}]) == {"episode_length": 5.0}
