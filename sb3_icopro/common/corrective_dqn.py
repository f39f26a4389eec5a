"""The DQN family of the corrective loop, now :mod:`sb3_icopro.common.corrective.dqn` (this path keeps working)."""

from sb3_icopro.common.corrective.checks import DEFAULT_STEPS_PER_ITERATION, default_steps_per_iteration
from sb3_icopro.common.corrective.dqn import REPLACED_DQN_KEYWORDS, CorrectiveDQN, reject_replaced_dqn_keywords
from sb3_icopro.common.corrective.propagation import PropagationBatch
from sb3_icopro.common.corrective.saving import LABELED_BUFFER_ENTRY

__all__ = [
    "DEFAULT_STEPS_PER_ITERATION",
    "LABELED_BUFFER_ENTRY",
    "REPLACED_DQN_KEYWORDS",
    "CorrectiveDQN",
    "PropagationBatch",
    "default_steps_per_iteration",
    "reject_replaced_dqn_keywords",
]
