"""What every cell of the benchmark matrix builds, as canonical JSON, to check that a refactor changes none of them.

    python -m sb3_icopro.benchmark.cells --out tests/data/benchmark_cells.json     # write the snapshot
    python -m sb3_icopro.benchmark.cells --check tests/data/benchmark_cells.json   # compare with it (what the test does)

A cell is one task x algorithm x labeler of the runner's matrix (:mod:`sb3_icopro.benchmark.run`; the human-error
labelers with the robustness benchmark's algorithms only, :func:`in_snapshot`), built as the runner builds a run
(seed 0, a label budget of :data:`BUDGET`), without training it. For each: the model class, its policy, every
constructor argument with the defaults filled in (classes and functions by their qualified names), and the labeler
with its nested settings; for the labeler's own policy, the expert and its epsilon. Per task: the training and the
evaluation env (VecEnv wrappers, the gym wrapper chain and its settings, the spaces, and a fingerprint of a seeded
rollout), and the env steps, evaluation interval and evaluation episodes of each mode. Per mode: the runs ``--mode
<mode>`` makes by default. Classes of the benchmark package itself are named by their module within it
(``run.EpsilonExpert``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import inspect
import json
import pathlib
import sys
import types
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_icopro.benchmark import run
from sb3_icopro.benchmark.human_errors import HUMAN_ERROR_LABELERS, ROBUSTNESS_ALGOS
from sb3_icopro.benchmark.spec import RunSpec
from sb3_icopro.benchmark.tasks import LABELER_AS_POLICY, LABELERS, MODES, TASKS, labeler_has_policy, labeler_runs_on
from sb3_icopro.benchmark.variants import ALGORITHMS
from sb3_icopro.envs import TRUE_REWARD_KEY

SEED = 0
BUDGET = 123
"""The label budget the cells are built with: a value no task uses, so the snapshot shows where it goes."""
ROLLOUT_STEPS = 40
# Attributes that differ between two constructions of the same object (Monitor's start time).
VOLATILE = {"t_start"}


PACKAGE = "sb3_icopro.benchmark."


def qualified_name(obj: Any) -> str:
    """``module.qualname``, the module of the benchmark package's own classes named within it."""
    module = obj.__module__
    return f"{module.removeprefix(PACKAGE)}.{obj.__qualname__}"


def describe(value: Any, depth: int = 0) -> Any:
    """A JSON value that says what ``value`` is: plain values as they are, classes and functions by name, objects
    as their class and attributes (nested objects likewise), arrays by shape, type and digest."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if np.isfinite(value) else repr(value)
    if isinstance(value, np.generic):
        return describe(value.item(), depth)
    if isinstance(value, np.ndarray):
        if value.size <= 16:
            return {"array": describe(value.tolist(), depth), "dtype": str(value.dtype)}
        return {"array": list(value.shape), "dtype": str(value.dtype), "sha256": hashlib.sha256(value.tobytes()).hexdigest()}
    if isinstance(value, type | types.FunctionType | types.BuiltinFunctionType):
        return qualified_name(value)
    if isinstance(value, types.MethodType):
        return {"method": value.__func__.__qualname__, "of": describe(value.__self__, depth + 1)}
    if isinstance(value, functools.partial):
        return {
            "partial": describe(value.func, depth),
            "args": describe(value.args, depth),
            "keywords": describe(value.keywords, depth),
        }
    if isinstance(value, gym.Space):
        return repr(value)
    if isinstance(value, np.random.Generator):
        return {"class": "numpy.random.Generator", "state": describe(value.bit_generator.state, depth)}
    if isinstance(value, dict):
        return {str(key): describe(item, depth + 1) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [describe(item, depth + 1) for item in value]
    if isinstance(value, set | frozenset):
        return sorted(describe(item, depth + 1) for item in value)
    if isinstance(value, gym.Env | VecEnv):
        return {"env": qualified_name(type(value))}
    if isinstance(value, BaseAlgorithm):  # a trained oracle: what it is and a digest of its weights
        digest = hashlib.sha256()
        for name, tensor in sorted(value.policy.state_dict().items()):
            digest.update(name.encode() + tensor.detach().cpu().numpy().tobytes())
        return {"class": qualified_name(type(value)), "parameters_sha256": digest.hexdigest()}
    if depth > 8:
        return {"class": qualified_name(type(value))}
    if dataclasses.is_dataclass(value) or hasattr(value, "__dict__"):
        attributes = dict(vars(value)) if hasattr(value, "__dict__") else {}
        if dataclasses.is_dataclass(value):
            attributes.update({field.name: getattr(value, field.name) for field in dataclasses.fields(value)})
        return {
            "class": qualified_name(type(value)),
            **{key: describe(item, depth + 1) for key, item in sorted(attributes.items()) if key not in VOLATILE},
        }
    return repr(value)


def constructor_arguments(cls: type, kwargs: dict[str, Any]) -> dict[str, Any]:
    """Every argument ``cls(policy, env, **kwargs)`` is constructed with: ``kwargs`` over the defaults, which are
    looked up along the classes a ``**kwargs`` passes them on to."""
    defaults: dict[str, Any] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        parameters = list(inspect.signature(vars(klass)["__init__"]).parameters.values())[1:]
        for parameter in parameters:
            if parameter.kind not in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
                defaults.setdefault(parameter.name, parameter.default)
        if not any(parameter.kind is parameter.VAR_KEYWORD for parameter in parameters):
            break
    unknown = set(kwargs) - set(defaults)
    if unknown:
        raise TypeError(f"{cls.__name__} takes no arguments {sorted(unknown)}")
    arguments = {**defaults, **kwargs}
    for name in ("policy", "env", "_init_setup_model"):
        arguments.pop(name, None)
    return {name: describe(value) for name, value in sorted(arguments.items())}


def describe_env(venv: VecEnv, steps: int = ROLLOUT_STEPS) -> dict[str, Any]:
    """The VecEnv wrappers, the gym wrappers of its first env (outermost first) and their settings, the spaces, and
    a digest of a rollout of ``steps`` steps from its (seeded) reset, the actions drawn with a fixed seed."""
    vec_wrappers = []
    inner: Any = venv
    while isinstance(inner, VecEnvWrapper):
        # class_attributes: the wrapped class's own attribute table (functions and their addresses)
        attributes = {key: value for key, value in vars(inner).items() if key not in ("venv", "class_attributes")}
        vec_wrappers.append({"class": qualified_name(type(inner)), **describe(attributes)})
        inner = inner.venv
    assert isinstance(inner, DummyVecEnv), "benchmark envs are DummyVecEnvs"
    vec_wrappers.append(
        {"class": qualified_name(type(inner)), "seeds": describe(inner._seeds), "options": describe(inner._options)}
    )
    wrappers = []
    env: Any = inner.envs[0]
    while isinstance(env, gym.Wrapper):
        attributes = {key: value for key, value in vars(env).items() if key != "env" and key not in VOLATILE}
        wrappers.append({"class": qualified_name(type(env)), **describe(attributes)})
        env = env.env
    unwrapped = {
        "class": qualified_name(type(env)),
        "spec": env.spec.id if env.spec is not None else None,
        "spec_kwargs": describe(env.spec.kwargs if env.spec is not None else None),
        "config": describe(getattr(env, "config", None)),
    }
    digest = hashlib.sha256()

    def add(*arrays: Any) -> None:
        for array in arrays:
            array = np.asarray(array)
            if array.dtype.kind == "f":
                array = np.round(array.astype(np.float64), 6)
            digest.update(array.tobytes())

    actions = np.random.default_rng(0)
    observations = venv.reset()
    add(observations)
    space = venv.action_space
    for _ in range(steps):
        if isinstance(space, gym.spaces.Box):
            action = actions.uniform(space.low, space.high, size=(venv.num_envs, *space.shape)).astype(space.dtype)
        else:
            action = actions.integers(space.n, size=venv.num_envs)  # type: ignore[attr-defined]
        observations, rewards, dones, infos = venv.step(action)
        add(observations, rewards, dones, [info[TRUE_REWARD_KEY] for info in infos])
    return {
        "num_envs": venv.num_envs,
        "observation_space": repr(venv.observation_space),
        "action_space": repr(venv.action_space),
        "vec_env": vec_wrappers,
        "wrappers": wrappers,
        "unwrapped": unwrapped,
        "rollout_sha256": digest.hexdigest(),
    }


def build_cell(task_name: str, algo_name: str, labeler: str, action_space: gym.spaces.Space) -> dict[str, Any]:
    """What ``run.run_one`` builds for one run of the cell (seed :data:`SEED`, budget :data:`BUDGET`)."""
    spec = RunSpec(task_name, algo_name, labeler, BUDGET, SEED, "full")
    if algo_name == LABELER_AS_POLICY:
        policy = run.labeler_policy(spec, action_space)
        return {"class": qualified_name(type(policy)), "policy": describe(policy)}
    cls, model_policy, kwargs = run.model_arguments(spec, action_space)
    return {"class": qualified_name(cls), "policy": describe(model_policy), "arguments": constructor_arguments(cls, kwargs)}


def mode_runs() -> dict[str, list[str]]:
    """The runs ``--mode <mode>`` makes with no other flag, as ``task/algo/labeler/budget/seed``."""
    runs: dict[str, list[str]] = {}
    prepare_csv = run.prepare_csv
    try:
        for mode in MODES:

            def capture(path: pathlib.Path, specs: list[RunSpec], _mode: str = mode) -> list[RunSpec]:
                runs[_mode] = ["/".join(spec.key) for spec in specs]
                return []  # nothing to run

            run.prepare_csv = capture
            run.main(["--mode", mode, "--out", "/nonexistent/cells.csv", "--jobs", "1"])
    finally:
        run.prepare_csv = prepare_csv
    return runs


def in_snapshot(algo_name: str, labeler: str) -> bool:
    """Whether the snapshot holds the cell: every algorithm with every labeler, but the human-error labelers with the
    robustness benchmark's algorithms only (the runner builds them with any), and the labeler's own policy only of
    the labelers that have one."""
    if algo_name == LABELER_AS_POLICY:
        return labeler_has_policy(labeler)
    return labeler not in HUMAN_ERROR_LABELERS or algo_name in ROBUSTNESS_ALGOS


def snapshot() -> dict[str, Any]:
    tasks: dict[str, Any] = {}
    cells: dict[str, Any] = {}
    for task_name, task in TASKS.items():
        train_env, eval_env = task.make_env(SEED, True), task.make_env(SEED + 10_000, False)
        tasks[task_name] = {
            "train_env": describe_env(train_env),
            "eval_env": describe_env(eval_env),
            "timesteps": task.timesteps,
            "eval_every": task.eval_every,
            "eval_episodes": task.eval_episodes,
        }
        action_space = eval_env.action_space
        train_env.close()
        eval_env.close()
        for algo_name in (*(name for name, algo in ALGORITHMS.items() if algo.runs_on(task_name)), LABELER_AS_POLICY):
            for labeler in filter(functools.partial(labeler_runs_on, task=task_name), LABELERS):
                if in_snapshot(algo_name, labeler):
                    cells[f"{task_name}/{algo_name}/{labeler}"] = build_cell(task_name, algo_name, labeler, action_space)
    return {"seed": SEED, "budget": BUDGET, "tasks": tasks, "cells": cells, "mode_runs": mode_runs()}


def dumps(report: dict[str, Any]) -> str:
    """One line per cell and per task (stable and diffable), keys sorted."""
    lines = ["{"]
    items = list(report.items())
    for index, (key, value) in enumerate(items):
        end = "," if index < len(items) - 1 else ""
        if isinstance(value, dict) and key in ("tasks", "cells", "mode_runs"):
            lines.append(f"  {json.dumps(key)}: {{")
            entries = sorted(value.items())
            for inner_index, (name, item) in enumerate(entries):
                inner_end = "," if inner_index < len(entries) - 1 else ""
                lines.append(f"    {json.dumps(name)}: {json.dumps(item, sort_keys=True)}{inner_end}")
            lines.append(f"  }}{end}")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value, sort_keys=True)}{end}")
    lines.append("}")
    return "\n".join(lines) + "\n"


def differences(expected: dict[str, Any], actual: dict[str, Any], path: str = "") -> list[str]:
    """Where two snapshots differ, as ``path: expected -> actual`` lines."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        found = []
        for key in sorted(set(expected) | set(actual)):
            where = f"{path}/{key}" if path else key
            if key not in actual:
                found.append(f"{where}: missing")
            elif key not in expected:
                found.append(f"{where}: unexpected {json.dumps(actual[key])[:200]}")
            else:
                found.extend(differences(expected[key], actual[key], where))
        return found
    if expected != actual:
        return [f"{path}: {json.dumps(expected)[:200]} -> {json.dumps(actual)[:200]}"]
    return []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", type=pathlib.Path, help="write the snapshot here")
    group.add_argument("--check", type=pathlib.Path, help="compare with this snapshot; exit 1 where they differ")
    args = parser.parse_args()
    report = json.loads(dumps(snapshot()))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(dumps(report))
        print(f"{len(report['cells'])} cells of {len(report['tasks'])} tasks: {args.out}")
        return
    found = differences(json.loads(args.check.read_text()), report)
    print("\n".join(found) or f"all {len(report['cells'])} cells as in {args.check}")
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
