"""One-change variants of the headline algorithms, to test one cause at a time against a task's settings.

Each is an :class:`~sb3_icopro.benchmark.tasks.Algo` whose overrides change one thing in the task's zoo entry. They are
not in the headline registry (:data:`~sb3_icopro.benchmark.tasks.ALGOS`); the runner knows them by name through
:data:`ALGORITHMS`. What each one measured is in the docs (docs/results.md and the pages it links to).
"""

from __future__ import annotations

from stable_baselines3 import DQN

from sb3_icopro import ICoPro, ICoProSAC
from sb3_icopro.benchmark.tasks import ALGOS, LABELER_AS_POLICY, Algo

SELECTION_VARIANTS = ("uncertainty", "disagreement", "td_error", "novelty")
"""The query selectors a variant picks its queries with, as ``"<name>+uniform"``: a quarter of each iteration's
queries stay uniform (docs/icopro.md, "Query selection")."""
HIGHWAY_TASKS = ("highway-fast", "highway-fast-20k")
# As a zoo entry would say it (a spec: built by algo_kwargs, and by sb3_icopro.train from -params).
EGO_ATTENTION_POLICY_KWARGS = {
    "features_extractor_class": {"class": "sb3_icopro.common.torch_layers.EgoAttentionExtractor", "call": False}
}

# Variants of ICoPro (and, with the attention network, of labels-only and DQN) on the discrete tasks.
DISCRETE_VARIANTS: dict[str, Algo] = {
    "icopro-start-cut": Algo(ICoPro, "icopro", {"segment_alignment": "start"}),
    "icopro-ft-lr-1e-4": Algo(ICoPro, "icopro", {"finetune_learning_rate": 1e-4}),
    "icopro-10-queries": Algo(ICoPro, "icopro", {"queries_per_iteration": 10}),
    "icopro-60-queries": Algo(ICoPro, "icopro", {"queries_per_iteration": 60}),
    "icopro-mlp-64": Algo(ICoPro, "icopro", {"policy": "MlpPolicy"}),
    # Q learns rescaled returns (the transformed Bellman operator of Ape-X DQfD), so the margin is in their units.
    "icopro-value-rescaling": Algo(ICoPro, "icopro", {"value_rescaling": True}),
    # The task's network with an ego-attention features extractor over the vehicle rows (highway only).
    **{
        f"{name}-attention": Algo(
            cls, config, {**kwargs, "policy_kwargs": EGO_ATTENTION_POLICY_KWARGS}, uses_labels, HIGHWAY_TASKS
        )
        for name, (cls, config, kwargs, uses_labels) in {
            "icopro": (ICoPro, "icopro", {}, True),
            "labels-only": (ICoPro, "icopro", {"use_td": False}, True),
            "dqn": (DQN, "dqn", {}, False),
        }.items()
    },
    # Corrections get half the label losses' weight, however many "all good" labels there are.
    "icopro-balanced": Algo(ICoPro, "icopro", {"correction_share": 0.5}),
    # The incremental finetune schedule (at its learning rate 1e-3 unless the entry sets one) against the reference
    # default (docs/results/cost.md, "The finetune phase").
    "icopro-ft-incremental": Algo(ICoPro, "icopro", {"finetune_schedule": "incremental"}),
    "icopro-balanced-ft-incremental": Algo(ICoPro, "icopro", {"correction_share": 0.5, "finetune_schedule": "incremental"}),
    # The task's settings, its queries chosen by a selector's score (and a uniform share).
    **{
        f"icopro-{name.replace('_', '-')}": Algo(ICoPro, "icopro", {"query_selection": f"{name}+uniform"})
        for name in SELECTION_VARIANTS
    },
}

# Variants of ICoProSAC on the continuous tasks.
CONTINUOUS_VARIANTS: dict[str, Algo] = {
    # One gradient step per env step in the propagation phase (SAC's own rate) instead of one pass over the recent
    # transitions (ICoPro's reference).
    "icopro-sac-sac-steps": Algo(ICoProSAC, "icopro_sac", {"gradient_steps": 1000}, continuous=True),
    # The actor's label terms measured on its squashed action, against the default "unsquashed" (before the tanh).
    "icopro-sac-squashed": Algo(ICoProSAC, "icopro_sac", {"label_loss_space": "squashed"}, continuous=True),
    # The entropy coefficient learned from 0.1 instead of SAC's 1.0.
    "icopro-sac-ent-0.1": Algo(ICoProSAC, "icopro_sac", {"ent_coef": "auto_0.1"}, continuous=True),
    # SAC's gradient steps, its actor loss scaled as TD3+BC scales its Q term (2.5 / mean |Q|) against the labels'.
    "icopro-sac-q-normalized": Algo(
        ICoProSAC, "icopro_sac", {"gradient_steps": 1000, "actor_q_normalization": 2.5}, continuous=True
    ),
    # icopro-sac-ent-0.1 with its queries chosen by a selector's score (and a uniform share).
    **{
        f"icopro-sac-ent-0.1-{name.replace('_', '-')}": Algo(
            ICoProSAC, "icopro_sac", {"ent_coef": "auto_0.1", "query_selection": f"{name}+uniform"}, continuous=True
        )
        for name in SELECTION_VARIANTS
    },
}

# Where each group of variants stands among the headline algorithms: the order of the matrix's runs (and so of the
# rows of a results CSV, and of the runs in the cells snapshot) is the order of ALGORITHMS.
_AFTER = {"labels-only": DISCRETE_VARIANTS, "labels-only-sac": CONTINUOUS_VARIANTS}

# Every algorithm the runner trains, by name: the headline ones and, after each family's, its variants.
ALGORITHMS: dict[str, Algo] = {}
for _name, _algo in ALGOS.items():
    ALGORITHMS[_name] = _algo
    ALGORITHMS.update(_AFTER.get(_name, {}))

ALGORITHM_NAMES = (*ALGORITHMS, LABELER_AS_POLICY)
"""The names ``--algos`` takes (and runs by default): every algorithm, then the labeler's own policy."""
