"""rl-zoo3 integration: algorithm registry, YAML object specs and the experiment manager ``sb3_icopro.train`` uses."""

from sb3_icopro.zoo.algos import ACTING_OBJECTS, ALGOS, acting_class, load_for_acting, register_algos
from sb3_icopro.zoo.specs import build_from_spec, import_object, is_spec

__all__ = [
    "ACTING_OBJECTS",
    "ALGOS",
    "acting_class",
    "build_from_spec",
    "import_object",
    "is_spec",
    "load_for_acting",
    "register_algos",
]
