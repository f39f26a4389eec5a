"""What the corrective algorithms share, as sb3-contrib groups a feature's pieces (``common/maskable/``).

- :mod:`~sb3_icopro.common.corrective.base`: :class:`CorrectiveAlgorithm`, the algorithm base (iteration schedule,
  collection hooks, queries, propagation minibatches, saving and loading);
- :mod:`~sb3_icopro.common.corrective.round`: :class:`QueryRound`, one iteration's candidate segments, queries and
  stored corrections, usable without an algorithm;
- :mod:`~sb3_icopro.common.corrective.dqn` and :mod:`~sb3_icopro.common.corrective.actor_critic`: the two families,
  :class:`CorrectiveDQN` (discrete actions) and :class:`CorrectiveActorCritic` (continuous actions);
- :mod:`~sb3_icopro.common.corrective.finetune`: :class:`FinetunePhase`, ICoPro's finetune loop, shared by ICoPro and
  ICoProSAC through a per-family step;
- :mod:`~sb3_icopro.common.corrective.checks`, :mod:`~sb3_icopro.common.corrective.buffers`,
  :mod:`~sb3_icopro.common.corrective.propagation`, :mod:`~sb3_icopro.common.corrective.reporting`,
  :mod:`~sb3_icopro.common.corrective.saving`: argument checks, the replay buffer's choice, the propagation
  minibatches, the ``diagnostics/`` logs, the labels inside a saved model.
"""

from sb3_icopro.common.corrective.actor_critic import CorrectiveActorCritic, LabelBatch
from sb3_icopro.common.corrective.base import CorrectiveAlgorithm, SelfCorrectiveAlgorithm
from sb3_icopro.common.corrective.checks import (
    DEFAULT_STEPS_PER_ITERATION,
    REPLACED_TRAIN_FREQ,
    ReplacedKeywords,
    check_corrective_parameters,
    default_steps_per_iteration,
    reject_replaced_keywords,
)
from sb3_icopro.common.corrective.dqn import REPLACED_DQN_KEYWORDS, CorrectiveDQN, reject_replaced_dqn_keywords
from sb3_icopro.common.corrective.finetune import FinetunePhase, FinetuneStep
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.corrective.round import QueryRound
from sb3_icopro.common.corrective.saving import LABELED_BUFFER_ENTRY
from sb3_icopro.common.segments import SEGMENT_ALIGNMENTS, Segment, SegmentAlignment, cut_segments

__all__ = [
    "DEFAULT_STEPS_PER_ITERATION",
    "LABELED_BUFFER_ENTRY",
    "REPLACED_DQN_KEYWORDS",
    "REPLACED_TRAIN_FREQ",
    "SEGMENT_ALIGNMENTS",
    "CorrectiveActorCritic",
    "CorrectiveAlgorithm",
    "CorrectiveDQN",
    "FinetunePhase",
    "FinetuneStep",
    "LabelBatch",
    "PropagationBatch",
    "QueryRound",
    "ReplacedKeywords",
    "Segment",
    "SegmentAlignment",
    "SelfCorrectiveAlgorithm",
    "check_corrective_parameters",
    "cut_segments",
    "default_steps_per_iteration",
    "reject_replaced_dqn_keywords",
    "reject_replaced_keywords",
]
