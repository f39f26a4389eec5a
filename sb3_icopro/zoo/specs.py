"""Objects described in YAML: ``{class: dotted.path, kwargs: {...}}``, nested, never evaluated as code.

A spec is a mapping with a ``class`` key and at most these others:

- ``kwargs``: keyword arguments, each itself a spec or a plain value;
- ``args``: positional arguments, likewise;
- ``method``: call this attribute of the class (e.g. ``load``, ``from_checkpoint``) instead of the class itself;
- ``call``: ``false`` to get the class (or its ``method``) itself, uncalled, e.g. a features extractor class
  for ``policy_kwargs`` (it then takes no ``args`` or ``kwargs``).

For example, a simulated labeler that corrects with a scripted CartPole controller, and one that corrects with a
trained DQN::

    labeler:
      class: sb3_icopro.labelers.OracleLabeler
      kwargs:
        model: {class: sb3_icopro.experts.CartPoleExpert}
        corrections_per_segment: 1

    labeler:
      class: sb3_icopro.labelers.OracleLabeler
      kwargs:
        model: {class: stable_baselines3.DQN, method: load, args: [oracles/pong_dqn.zip], kwargs: {device: cpu}}

and a smaller CNN for the policy::

    policy_kwargs:
      features_extractor_class: {class: sb3_icopro.common.torch_layers.SmallAtariCNN, call: false}
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

SPEC_KEYS = frozenset({"class", "kwargs", "args", "method", "call"})


def is_spec(value: Any) -> bool:
    """Whether ``value`` is a mapping with a ``class`` key (a spec, well-formed or not)."""
    return isinstance(value, Mapping) and "class" in value


def import_object(path: str) -> Any:
    """The object at a dotted path, ``package.module.Name`` (or ``package.module:Name``).

    :raises ImportError: naming the path, when no module along it has the attribute
    """
    if not isinstance(path, str) or not path:
        raise TypeError(f"A spec's class must be a dotted path string, got {path!r}")
    module_path, _, attribute = path.replace(":", ".").rpartition(".")
    if not module_path:
        raise ImportError(f"{path!r} is not a dotted path (package.module.Name)")
    try:
        module = importlib.import_module(module_path)
    except ModuleNotFoundError as error:
        if error.name is None or not module_path.startswith(error.name):
            raise  # the module exists but needs another one that is missing
        try:  # package.module.Class.attribute
            module = import_object(module_path)
        except ImportError:
            raise error from None
    try:
        return getattr(module, attribute)
    except AttributeError as error:
        raise ImportError(f"{module_path} has no attribute {attribute!r} (from spec class {path!r})") from error


def build_from_spec(spec: Any) -> Any:
    """Build what a spec describes, building nested specs first; lists and plain mappings are walked.

    Anything that is not a spec is returned as it is (a copy for lists and mappings); strings are never
    evaluated.

    :raises ValueError: for a mapping with a ``class`` key and keys other than :data:`SPEC_KEYS`
    """
    if is_spec(spec):
        unknown = set(spec) - SPEC_KEYS
        if unknown:
            raise ValueError(f"Unknown keys {sorted(unknown)} in spec of {spec['class']!r}: a spec takes {sorted(SPEC_KEYS)}")
        target = import_object(spec["class"])
        if spec.get("method") is not None:
            target = getattr(target, spec["method"])
        call = spec.get("call", True)
        if not isinstance(call, bool):
            raise ValueError(f"In the spec of {spec['class']!r}, call must be true or false, got {call!r}")
        if not call:
            if spec.get("args") or spec.get("kwargs"):
                raise ValueError(f"The spec of {spec['class']!r} has call: false, so it takes no args or kwargs")
            return target
        args = spec.get("args") or []
        kwargs = spec.get("kwargs") or {}
        if not isinstance(args, list | tuple) or not isinstance(kwargs, Mapping):
            raise ValueError(f"In the spec of {spec['class']!r}, args must be a list and kwargs a mapping")
        return target(
            *[build_from_spec(value) for value in args], **{key: build_from_spec(value) for key, value in kwargs.items()}
        )
    if isinstance(spec, Mapping):
        return {key: build_from_spec(value) for key, value in spec.items()}
    if type(spec) in (list, tuple):  # not subclasses such as named tuples, which are returned as they are
        return type(spec)(build_from_spec(value) for value in spec)
    return spec
