"""The benchmark harness must not rot: its smoke mode runs every algorithm and writes the documented schema."""

import csv
import json
import os
import pathlib
import subprocess
import sys

BENCHMARKS = pathlib.Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

from run import FIELDS  # noqa: E402
from tasks import ALGORITHM_NAMES  # noqa: E402


def run(*args: str) -> str:
    result = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_smoke_mode_runs_every_algorithm_and_resumes(tmp_path):
    out = tmp_path / "smoke.csv"
    run(str(BENCHMARKS / "run.py"), "--mode", "smoke", "--out", str(out), "--jobs", "2")
    with open(out, newline="") as file:
        reader = csv.DictReader(file)
        assert reader.fieldnames == FIELDS
        rows = list(reader)
    assert {row["algo"] for row in rows} == set(ALGORITHM_NAMES)
    assert all(int(row["env_steps"]) > 0 and float(row["wall_seconds"]) >= 0 for row in rows)
    labeled = [row for row in rows if row["algo"] not in ("dqn", "labeler")]
    assert all(int(row["labels_used"]) > 0 for row in labeled)
    assert {row["env_steps"] for row in rows if row["algo"] == "icopro"} == {"500", "1000"}
    # A second call finds every run finished and leaves the results as they were.
    before = out.read_text()
    assert "0 to run" in run(str(BENCHMARKS / "run.py"), "--mode", "smoke", "--out", str(out))
    assert out.read_text() == before

    # Each trained run leaves its SB3 CSV log, one row per iteration with the diagnostics (DQN: none).
    icopro_log = tmp_path / "smoke_logs" / "cartpole-zero_icopro_expert_200_0" / "progress.csv"
    with open(icopro_log, newline="") as file:
        log_rows = [row for row in csv.DictReader(file) if row["train/iteration"]]
    assert [row["train/iteration"] for row in log_rows] == ["1", "2"]
    assert all(0 <= float(row["diagnostics/propagation_agreement"]) <= 1 for row in log_rows)
    assert (tmp_path / "smoke_logs" / "cartpole-zero_dqn_expert_200_0" / "progress.csv").exists()

    figures = tmp_path / "figures"
    table = run(str(BENCHMARKS / "plot.py"), str(out), "--out", str(figures), "--table", "--diagnostics")
    assert (figures / "benchmark_cartpole-zero.png").stat().st_size > 10_000
    assert (figures / "diagnostics_cartpole-zero.png").stat().st_size > 10_000
    assert (figures / "greedy_actions_cartpole-zero.png").stat().st_size > 10_000
    assert all(f"| {name}" in table for name in ("icopro (expert)", "dqn", "pvp (expert)", "labeler (expert)"))
    assert "| cartpole-zero | icopro (expert) | 2 |" in table  # the diagnostics table, at the last iteration


def test_interrupted_run_is_made_again(tmp_path):
    out = tmp_path / "partial.csv"
    header = ",".join(FIELDS)
    # A run that stopped after its first evaluation (the smoke task ends at 1000 steps).
    partial = "cartpole-zero,pvp,expert,200,0,500,10,10,9.5,0.5,0.0,1.0,300.0,abc"
    out.write_text(f"{header}\n{partial}\n")
    stdout = run(str(BENCHMARKS / "run.py"), "--mode", "smoke", "--algos", "pvp", "--out", str(out))
    assert "1 to run" in stdout
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [row["env_steps"] for row in rows] == ["500", "1000"] and rows[0]["commit"] != "abc"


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
    from tasks import TASKS

    for name, task in TASKS.items():
        env = task.make_env(0, True)
        expert = task.make_expert("labeler")
        observations = env.reset()
        for _ in range(6):
            observations, _, _, infos = env.step(np.array([env.action_space.sample()]))
        actions, _ = expert.predict(observations, infos=infos)
        actions = np.atleast_1d(actions)
        assert actions.shape == (1,) and 0 <= int(actions[0]) < env.action_space.n, name
        env.close()


def test_label_fit_reports_each_finetune_setting(tmp_path):
    out = tmp_path / "fit.json"
    run(str(BENCHMARKS / "label_fit.py"), "--task", "cartpole-zero", "--iterations", "2", "--epochs", "5", "--out", str(out))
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


def test_gpu_script_runs_on_a_cpu_with_a_tiny_budget(tmp_path):
    """benchmarks/gpu.sh without its set-up, a budget of seconds and tiny iterations: the report it writes."""
    out = tmp_path / "gpu.json"
    sizes = ["steps_per_iteration=100", "segment_length=10", "queries_per_iteration=2", "propagation_recent_iterations=2"]
    sizes += ["buffer_size=1000", "labeled_buffer_size=500", "learning_starts=50", "icopro.finetune_max_epochs=2"]
    env = {**os.environ, "GPU_SKIP_SETUP": "1", "PYTHON": sys.executable, "GPU_BUDGET_SECONDS": "4", "GPU_OUT": str(out)}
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
        assert measured["env_steps"] > 0 and measured["env_steps_per_second"] > 0 and measured["training_seconds"] >= 4
        assert len(measured["true_return_greedy"]) == 1 and -21 <= measured["true_return_greedy"][0] <= 21
    assert report["icopro"]["iterations"] >= 1 and report["icopro"]["gradient_steps"] > 0
    assert report["icopro"]["hyperparameters"]["steps_per_iteration"] == 100
    assert report["dqn"]["hyperparameters"]["learning_starts"] == 50


def test_every_cell_builds_what_the_snapshot_says():
    """Each task x algorithm x labeler builds the model, env, labeler and evaluation of tests/data/benchmark_cells.json
    (written at commit 7875b37, before the settings moved to zoo_configs/), so the results in docs/results.md stay
    reproducible; after a deliberate change, rewrite it with ``python benchmarks/cells.py --out
    tests/data/benchmark_cells.json`` and say why in the commit. In a process of its own: importing rl-zoo3, as other
    tests do, replaces gymnasium's TimeLimit, which the benchmark's envs never had."""
    snapshot = pathlib.Path(__file__).parent / "data" / "benchmark_cells.json"
    assert len(json.loads(snapshot.read_text())["cells"]) == 300
    assert "all 300 cells as in" in run(str(BENCHMARKS / "cells.py"), "--check", str(snapshot))
