"""The ``python -m sb3_icopro.train`` command line of each run of the matrix (``--commands``)."""

from __future__ import annotations

import json
import shlex
from typing import Any

import gymnasium as gym

from sb3_icopro.benchmark.spec import RunSpec
from sb3_icopro.benchmark.tasks import LABELER_AS_POLICY, TASKS, labeler_spec
from sb3_icopro.benchmark.variants import ALGORITHMS


def python_literal(value: Any) -> str:
    """``value`` as a Python expression with double-quoted strings (rl-zoo3 evaluates ``-params`` values), so that a
    shell quotes the whole of it in single quotes."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(key)}: {python_literal(item)}" for key, item in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(python_literal(item) for item in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def train_command(spec: RunSpec, action_space: gym.spaces.Space) -> list[str] | None:
    """The ``python -m sb3_icopro.train`` command line that trains the run's model (``None`` for the labeler's own
    policy, which is not trained): the task's zoo entry, with ``-params`` for what the run changes in it.

    It builds the run's model, env and labeler, and trains the same network, bit for bit, with one torch thread as
    here (``tests/test_benchmarks.py``). Only the evaluations differ: rl-zoo3's run on its own evaluation env, at the
    env step that ends an iteration's collection, before that iteration's training; this harness's after it.
    """
    if spec.algo == LABELER_AS_POLICY:
        return None
    task, algo = TASKS[spec.task], ALGORITHMS[spec.algo]
    entry = task.entry(algo.config)
    command = ["python", "-m", "sb3_icopro.train", "--algo", algo.config, "--env", task.env_id]
    command += ["-conf", f"zoo_configs/{algo.config}.yml", "--seed", str(spec.seed), "--num-threads", "1"]
    if task.timesteps[spec.mode] != task.timesteps["full"]:
        command += ["-n", str(task.timesteps[spec.mode])]
    command += ["--eval-freq", str(task.eval_every[spec.mode]), "--eval-episodes", str(task.eval_episodes[spec.mode])]
    params = dict(algo.kwargs)
    if algo.uses_labels and spec.budget != entry.get("max_labels"):
        params["max_labels"] = spec.budget
    if algo.uses_labels and spec.labeler != "expert":
        params["labeler"] = labeler_spec(task, algo, spec.labeler, action_space, spec.seed)
    if params:
        command += ["-params", *(f"{key}:{python_literal(value)}" for key, value in params.items())]
    return command


def print_commands(specs: list[RunSpec]) -> None:
    """Print each run's :func:`train_command`, shell-quoted."""
    action_spaces: dict[str, gym.spaces.Space] = {}
    for spec in specs:
        if spec.task not in action_spaces:
            env = TASKS[spec.task].make_env(0, False)
            action_spaces[spec.task] = env.action_space
            env.close()
        command = train_command(spec, action_spaces[spec.task])
        if command is None:
            print(f"# {'/'.join(spec.key)}: not trained (the labeler's own policy)")
        else:
            print(f"# {'/'.join(spec.key)}\n{shlex.join(command)}")
