"""The robustness benchmark: its human-error labelers build on their tasks as documented, the runner's matrix runs
them where they exist, and the study's table and figure read a matrix CSV right."""

import ast
import dataclasses

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from scipy import stats

from sb3_icopro.benchmark import robustness
from sb3_icopro.benchmark.commands import train_command
from sb3_icopro.benchmark.human_errors import (
    FLOOR,
    HUMAN_ERROR_LABELERS,
    IMPERFECTIONS,
    ROBUSTNESS_ALGOS,
    ROBUSTNESS_TASKS,
    human_error_spec,
    level_of,
)
from sb3_icopro.benchmark.run import labeler_policy
from sb3_icopro.benchmark.spec import RunSpec, matrix
from sb3_icopro.benchmark.tasks import ALGOS, LABELER_AS_POLICY, LABELERS, TASKS, labeler_runs_on, labeler_spec, make_labeler
from sb3_icopro.labelers import BiasedLabeler, BoltzmannLabeler, InconsistentLabeler, LateLabeler, SkippingLabeler
from sb3_icopro.zoo.specs import build_from_spec

# As docs and benchmarks/studies/README.md say: wrapper, the parameter the level sets, the levels, where it runs.
DOCUMENTED = {
    "boltzmann": (BoltzmannLabeler, "temperature", (0.05, 0.1, 0.2), ("highway-fast-20k",)),
    "late": (LateLabeler, "delay", (1, 2, 4), ("cartpole-zero", "highway-fast-20k")),
    "biased": (BiasedLabeler, "unsure_prob", (0.25, 0.5, 0.75), ("cartpole-zero", "highway-fast-20k")),
    "skip": (SkippingLabeler, "skip_prob", (0.25, 0.5, 0.75), ("cartpole-zero", "highway-fast-20k")),
    "inconsistent": (InconsistentLabeler, "change_prob", (0.25, 0.5, 0.75), ()),
}
LABEL_ALGOS = [algo for algo in ROBUSTNESS_ALGOS if ALGOS[algo].uses_labels]


@pytest.fixture(scope="module")
def action_spaces():
    spaces = {}
    for name in ROBUSTNESS_TASKS:
        env = TASKS[name].make_env(0, False)
        spaces[name] = env.action_space
        env.close()
    return spaces


def test_the_names_and_levels_are_as_documented():
    assert set(IMPERFECTIONS) == set(DOCUMENTED)
    for name, (cls, parameter, levels, tasks) in DOCUMENTED.items():
        imperfection = IMPERFECTIONS[name]
        assert (imperfection.wrapper, imperfection.parameter) == (cls.__name__, parameter)
        assert imperfection.levels == levels and imperfection.tasks == tasks
        assert len(levels) + 1 >= 4  # with level 0, the expert
        for level in levels:
            labeler = f"{name}-{level:g}"
            assert HUMAN_ERROR_LABELERS[labeler] == (name, level) and labeler in LABELERS
            assert level_of(labeler, name) == level and level_of(labeler, "late" if name != "late" else "skip") is None
        assert level_of("expert", name) == 0
    assert {"boltzmann-0.1", "late-2", "biased-0.5", "skip-0.25", "inconsistent-0.5"} <= set(HUMAN_ERROR_LABELERS)
    assert level_of("noisy", "late") is None


@pytest.mark.parametrize("task_name", ROBUSTNESS_TASKS)
def test_each_labeler_builds_on_each_task_it_runs_on_with_its_level_around_the_expert(task_name, action_spaces):
    task, space = TASKS[task_name], action_spaces[task_name]
    built = 0
    for labeler, (name, level) in HUMAN_ERROR_LABELERS.items():
        cls, parameter, _, tasks = DOCUMENTED[name]
        assert labeler_runs_on(labeler, task_name) == (task_name in tasks)
        if task_name not in tasks:
            continue
        for algo in LABEL_ALGOS:
            expert = make_labeler(task, ALGOS[algo], "expert", space, seed=7)
            wrapped = make_labeler(task, ALGOS[algo], labeler, space, seed=7)
            assert type(wrapped) is cls, labeler
            assert getattr(wrapped, parameter) == level and wrapped.seed == 7
            assert wrapped.base.name == expert.name  # the task's own labeler, unchanged underneath
            if name == "biased":
                assert wrapped.preferred_action == {"cartpole-zero": 0, "highway-fast-20k": 1}[task_name]
            assert f"{parameter}={level:g}" in wrapped.name
            built += 1
    assert built == len(LABEL_ALGOS) * (12 if task_name == "highway-fast-20k" else 9)


def test_where_a_labeler_does_not_run_the_error_says_why(action_spaces):
    cartpole = TASKS["cartpole-zero"]
    with pytest.raises(ValueError, match=r"'boltzmann-0.1' labeler on task 'cartpole-zero'.*CartPoleExpert has none"):
        labeler_spec(cartpole, ALGOS["icopro"], "boltzmann-0.1", action_spaces["cartpole-zero"], 0)
    with pytest.raises(ValueError, match=r"runs on no task yet.*observations are continuous"):
        labeler_spec(cartpole, ALGOS["icopro"], "inconsistent-0.5", action_spaces["cartpole-zero"], 0)
    with pytest.raises(ValueError, match="'late-2' labeler on task 'pong'"):
        labeler_spec(TASKS["pong"], ALGOS["icopro"], "late-2", action_spaces["cartpole-zero"], 0)
    with pytest.raises(ValueError, match="Unknown labeler 'late-3'"):
        labeler_spec(cartpole, ALGOS["icopro"], "late-3", action_spaces["cartpole-zero"], 0)
    with pytest.raises(ValueError, match="has no policy of its own"):
        labeler_policy(RunSpec("cartpole-zero", LABELER_AS_POLICY, "late-2", 500, 0, "smoke"), action_spaces["cartpole-zero"])


def test_inconsistent_builds_once_a_task_lists_it(monkeypatch, action_spaces):
    """Its spec is ready for a task whose states recur (a MinAtar game): the wrapper, with the action count."""
    monkeypatch.setitem(
        IMPERFECTIONS, "inconsistent", dataclasses.replace(IMPERFECTIONS["inconsistent"], tasks=("cartpole-zero",))
    )
    base = TASKS["cartpole-zero"].entry()["labeler"]
    built = build_from_spec(human_error_spec("inconsistent-0.75", "cartpole-zero", base, action_spaces["cartpole-zero"], 4))
    assert isinstance(built, InconsistentLabeler)
    assert (built.change_prob, built.n_actions, built.seed, built.base.name) == (0.75, 2, 4, "OracleLabeler(CartPoleExpert)")


def test_the_matrix_runs_each_labeler_where_it_exists_and_dqn_once():
    labelers = ["expert", "late-2", "boltzmann-0.1", "inconsistent-0.5"]
    specs = matrix("full", list(ROBUSTNESS_TASKS), [*ROBUSTNESS_ALGOS, LABELER_AS_POLICY], labelers, [500], [0, 1, 2])
    keys = {(spec.task, spec.algo, spec.labeler) for spec in specs}
    assert len(specs) == len(keys) * 3
    assert {key for key in keys if key[1] == LABELER_AS_POLICY} == {
        (task, LABELER_AS_POLICY, "expert") for task in ROBUSTNESS_TASKS
    }
    assert {key for key in keys if key[1] == FLOOR} == {(task, FLOOR, "expert") for task in ROBUSTNESS_TASKS}
    assert {key[2] for key in keys if key[0] == "cartpole-zero"} == {"expert", "late-2"}
    assert {key[2] for key in keys if key[0] == "highway-fast-20k"} == {"expert", "late-2", "boltzmann-0.1"}
    # 5 algorithms with labels x (2 + 3 labelers), DQN twice, the expert's own policy twice
    assert len(keys) == 5 * 5 + 2 + 2


def test_a_runs_train_command_carries_the_wrapped_labeler(action_spaces):
    command = train_command(
        RunSpec("highway-fast-20k", "pvp", "biased-0.5", 1000, 2, "full"), action_spaces["highway-fast-20k"]
    )
    params = command[command.index("-params") + 1 :]
    (labeler,) = [param for param in params if param.startswith("labeler:")]
    spec = ast.literal_eval(labeler.removeprefix("labeler:"))  # a Python literal, as rl-zoo3 reads -params
    built = build_from_spec(spec)
    assert isinstance(built, BiasedLabeler) and (built.unsure_prob, built.preferred_action, built.seed) == (0.5, 1, 2)


# ------------------------------------------------------------------------------------------------------ the study
# Final true returns per seed (the run's last evaluation; an earlier one, at 500 steps, is -1000 and must not count).
CONSTRUCTED = {
    ("dqn", "expert"): [9, 10, 11],  # the floor: mean 10, t-interval +- 2.48
    ("icopro", "expert"): [100, 100, 100],
    ("icopro", "late-1"): [48, 50, 52],
    ("icopro", "late-2"): [8, 9, 10],  # below the floor's mean, its interval (9 +- 2.48) not wholly
    ("icopro", "late-4"): [30, 30, 30],  # above again: the crossing is still the lowest level below
    ("icopro", "skip-0.25"): [5, 5, 5],  # below, wholly
    ("pvp", "expert"): [19, 20, 21],
    ("pvp", "late-1"): [19, 20, 21],
    ("pvp", "late-2"): [19, 20, 21],
    ("pvp", "late-4"): [11, 11, 11],
    ("rlif", "expert"): [1, 2, 3],  # below at the expert already, wholly (2 + 2.48 < 10)
    ("rlif", "late-1"): [1, 2, 3],
}


def constructed_csv(path, runs=CONSTRUCTED):
    rows = []
    for (algo, labeler), returns in runs.items():
        for seed, value in enumerate(returns):
            for env_steps, true_return in ((500, -1000.0), (1000, float(value))):
                key = dict(task="cartpole-zero", algo=algo, labeler=labeler, budget=500, seed=seed)
                rows.append({**key, "env_steps": env_steps, "true_return": true_return, "proxy_return": 0.0})
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_the_table_finds_the_level_at_which_each_algorithm_falls_below_dqn(tmp_path):
    frame = pd.read_csv(constructed_csv(tmp_path / "robustness.csv"))
    lines = robustness.crossing_table(frame).splitlines()
    assert lines[0] == "| task | imperfection (parameter) | DQN on the proxy | icopro | pvp | rlif |"
    assert lines[2] == "| cartpole-zero | late (delay) | 10.0 +- 2.5 | 2 | never (to 4) | 0* |"
    # pvp and rlif were not run with a skipping labeler: no cell, not "never"
    assert lines[3] == "| cartpole-zero | skip (skip_prob) | 10.0 +- 2.5 | 0.25* |  |  |"
    assert len(lines) == 4
    late = robustness.levels(frame).query("imperfection == 'late' and algo == 'icopro'").sort_values("level")
    assert late["level"].tolist() == [0, 1, 2, 4] and late["mean"].tolist() == [100, 50, 9, 30]
    np.testing.assert_allclose(late["ci"].iloc[2], stats.t.ppf(0.975, 2) / np.sqrt(3))
    assert "| icopro | 100.0 +- 0.0 | 50.0 +- 5.0 | 9.0 +- 2.5 | 30.0 +- 0.0 | 3 |" in robustness.values_table(frame)


def test_the_figure_has_a_panel_per_imperfection_a_line_per_algorithm_and_the_floor(tmp_path):
    frame = pd.read_csv(constructed_csv(tmp_path / "robustness.csv"))
    figure = robustness.figure(frame, "cartpole-zero")
    late, skip = figure.axes[:2]
    assert late.get_xlabel() == "late: delay" and skip.get_xlabel() == "skip: skip_prob"
    lines = {line.get_label(): line for line in late.get_lines()}
    assert set(lines) == {"icopro", "pvp", "rlif", "dqn (proxy)"}
    assert lines["icopro"].get_xdata().tolist() == [0, 1, 2, 4]
    assert lines["icopro"].get_ydata().tolist() == [100, 50, 9, 30]
    assert list(lines["dqn (proxy)"].get_ydata()) == [10, 10]
    assert len(late.collections) == 3  # a band per algorithm
    assert {line.get_label() for line in skip.get_lines()} == {"icopro", "dqn (proxy)"}
    plt.close(figure)
    written = robustness.plot(frame, tmp_path / "figures")
    assert [path.name for path in written] == ["robustness_cartpole-zero.png"] and written[0].stat().st_size > 0


def test_the_command_line_writes_the_figure_and_prints_the_tables(tmp_path, capsys):
    csv = constructed_csv(tmp_path / "robustness.csv")
    robustness.main([str(csv), "--out", str(tmp_path / "figures"), "--table"])
    out = capsys.readouterr().out
    assert "| cartpole-zero | late (delay) | 10.0 +- 2.5 | 2 | never (to 4) | 0* |" in out
    assert "### cartpole-zero: late (delay)" in out
    assert (tmp_path / "figures" / "robustness_cartpole-zero.png").is_file()


def test_a_csv_without_the_floor_or_with_other_labelers_is_refused(tmp_path):
    no_floor = {key: value for key, value in CONSTRUCTED.items() if key[0] != "dqn"}
    with pytest.raises(ValueError, match="No 'dqn' runs on task 'cartpole-zero'"):
        robustness.crossing_table(pd.read_csv(constructed_csv(tmp_path / "a.csv", no_floor)))
    noisy = {**CONSTRUCTED, ("icopro", "noisy"): [1, 2, 3]}
    with pytest.raises(ValueError, match=r"\['noisy'\] are neither 'expert' nor a human-error labeler"):
        robustness.levels(pd.read_csv(constructed_csv(tmp_path / "b.csv", noisy)))
    frame = pd.read_csv(constructed_csv(tmp_path / "c.csv"))
    frame.loc[frame["labeler"] == "late-4", "budget"] = 1000
    with pytest.raises(ValueError, match=r"\['cartpole-zero'\] have runs of several label budgets"):
        robustness.levels(frame)
