"""The algorithms rl-zoo3 can train and enjoy under ``--algo``, and a light way to load them only to act."""

from __future__ import annotations

import importlib
import io
import pathlib
import sys
from collections.abc import Mapping
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv

from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC

ALGOS: dict[str, type[BaseAlgorithm]] = {
    "icopro": ICoPro,
    "pvp": PVP,
    "rlif": RLIF,
    "dqfd": DQfD,
    "icopro_sac": ICoProSAC,
    "pvp_td3": PVPTD3,
}
"""``--algo`` name -> class; each has ``zoo_configs/<name>.yml``. New algorithms add themselves here."""

ACTING_OBJECTS: dict[str, Any] = {
    "n_envs": 1,
    "buffer_size": 2,
    "optimize_memory_usage": False,
    "steps_per_iteration": 1,
    "segment_length": 1,
    "labeled_buffer_size": 1,
}
"""Saved attributes replaced when a model is loaded only to act, so its buffers take no memory (keys a model
does not have are ignored)."""


def register_algos(algos: Mapping[str, type[BaseAlgorithm]] | None = None) -> None:
    """Add ``algos`` (default :data:`ALGOS`) to rl-zoo3's algorithm table, and their hyperparameter samplers.

    rl-zoo3 keeps one dict, ``rl_zoo3.utils.ALGOS``, that its modules import by name; it is updated in place, with
    any other ``ALGOS`` dict an imported rl-zoo3 module holds. The samplers of :mod:`sb3_icopro.zoo.optimize` go to
    ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` (and their converter to ``HYPERPARAMS_CONVERTER``).
    """
    algos = ALGOS if algos is None else algos
    # rl-zoo3 and optuna are imported here, not with this module: importing rl-zoo3 replaces gymnasium's TimeLimit
    # by its own, which code that only builds envs and models (e.g. sb3_icopro.benchmark.tasks) must not get.
    importlib.import_module("rl_zoo3.exp_manager")
    from sb3_icopro.zoo.optimize import register_samplers

    register_samplers()
    tables = {
        id(module.ALGOS): module.ALGOS
        for name, module in list(sys.modules.items())
        if name.split(".")[0] == "rl_zoo3" and isinstance(getattr(module, "ALGOS", None), dict)
    }
    for table in tables.values():
        table.update(algos)


def load_for_acting(
    algo_class: type[BaseAlgorithm],
    path: str | pathlib.Path | io.BufferedIOBase,
    env: GymEnv | None = None,
    device: th.device | str = "auto",
    custom_objects: dict[str, Any] | None = None,
    **kwargs: Any,
) -> BaseAlgorithm:
    """Load a saved model to act only (``predict``): buffers of minimal size, labels not read.

    Uses SB3's own ``load``, not the class's: an ICoPro model comes back without its labels, which ``predict`` does
    not need, and without the memory of its replay and labeled buffers.

    :param algo_class: the class that saved the model
    :param path: the ``.zip`` file
    :param env: an env to attach (usually none)
    :param device: where the networks go
    :param custom_objects: saved attributes to replace (on top of :data:`ACTING_OBJECTS`)
    :param kwargs: attributes to set, as for SB3's ``load``
    """
    objects = {**ACTING_OBJECTS, **(custom_objects or {})}
    for key in ("buffer_size", "labeled_buffer_size"):
        kwargs.pop(key, None)  # rl-zoo3's enjoy passes buffer_size=1 to off-policy algorithms
    return BaseAlgorithm.load.__func__(algo_class, path, env=env, device=device, custom_objects=objects, **kwargs)  # type: ignore[attr-defined]


def acting_class(algo_class: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    """A subclass of ``algo_class`` whose ``load`` is :func:`load_for_acting` (what rl-zoo3's enjoy calls)."""

    def load(cls: type[BaseAlgorithm], path: Any, env: GymEnv | None = None, device: Any = "auto", **kwargs: Any) -> Any:
        return load_for_acting(algo_class, path, env=env, device=device, **kwargs)

    return type(algo_class.__name__, (algo_class,), {"load": classmethod(load), "__module__": __name__})
