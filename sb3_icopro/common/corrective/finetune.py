"""ICoPro's finetune phase, shared by ICoPro and ICoProSAC: fit the labels alone until they are fitted well enough.

:class:`FinetunePhase` runs the loop, with a fresh optimizer each phase (as in the reference); each family gives
one step of it (:meth:`FinetunePhase.finetune_step`: the loss on a batch of labels and which labels the policy
fits) and its gradient step. It also holds and checks the parameters of ICoPro's phases that both share.

Two schedules (``finetune_schedule``):

- ``"reference"`` (default): the paper's code: epochs over every label until the accuracy target or
  ``finetune_max_epochs``.
- ``"incremental"``: what is new is fitted, what is old is kept. Each minibatch holds up to
  ``finetune_new_share`` of the batch of this phase's new labels (every new label once a pass) and is filled with
  older labels drawn uniformly; at most ``finetune_max_passes`` passes over the new labels, stopping after the pass
  whose (weighted) accuracy reaches ``finetune_target_accuracy``. Its cost grows with the new labels, not with the
  label set; a phase with no new label makes no update. It keeps CartPole-zero's return at 2% of the reference's
  updates, but not the fit of the corrections on highway and Freeway (docs/results/cost.md), so it is not the
  default.

Either stops early after ``finetune_patience`` passes (epochs) without a better accuracy, when set.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_icopro.common.corrective.base import CorrectiveAlgorithm

FINETUNE_SCHEDULES = ("incremental", "reference")


@dataclass
class FinetuneStep:
    """One finetune minibatch.

    :param loss: the loss to minimise
    :param fitted: (N,) 1.0 where the policy fits the label, else 0.0
    :param weights: (N,) the labels' ``correction_share`` weights, or None (all 1)
    """

    loss: th.Tensor
    fitted: th.Tensor
    weights: th.Tensor | None


class FinetunePhase(CorrectiveAlgorithm):
    """Mixin (first among the bases) for ICoPro's phases on a corrective algorithm family.

    The subclass calls :meth:`_init_icopro_phases` in its ``__init__`` and implements :meth:`finetune_parameters`,
    :meth:`finetune_step` and :meth:`finetune_gradient_step`.
    """

    def _init_icopro_phases(
        self,
        *,
        use_finetune: bool,
        finetune_target_accuracy: float,
        finetune_max_epochs: int,
        finetune_learning_rate: float,
        finetune_schedule: str,
        finetune_max_passes: int,
        finetune_new_share: float,
        finetune_patience: int | None,
        label_weight: float,
        pseudo_label_weight: float,
        use_pseudo_labels: bool,
        use_td: bool,
        margin: float,
        correction_share: float | None,
    ) -> None:
        """Set the finetune and propagation parameters (documented by :class:`~sb3_icopro.icopro.ICoPro`)."""
        self.use_finetune = use_finetune
        self.finetune_target_accuracy = finetune_target_accuracy
        self.finetune_max_epochs = finetune_max_epochs
        self.finetune_learning_rate = finetune_learning_rate
        self.finetune_schedule = finetune_schedule
        self.finetune_max_passes = finetune_max_passes
        self.finetune_new_share = finetune_new_share
        self.finetune_patience = finetune_patience
        # Labels [0, n_finetuned_labels) of the labeled buffer were in an earlier finetune phase (labels are only
        # appended): the incremental schedule's "new" labels are the others.
        self.n_finetuned_labels = 0
        self.label_weight = label_weight
        self.pseudo_label_weight = pseudo_label_weight
        self.use_pseudo_labels = use_pseudo_labels
        self.use_td = use_td
        self.margin = margin
        self.correction_share = correction_share
        self.n_finetune_updates = 0

    def _check_hyperparameters(self) -> None:
        super()._check_hyperparameters()
        if not 0.0 < self.finetune_target_accuracy <= 1.0:
            raise ValueError(f"finetune_target_accuracy must lie in (0, 1], got {self.finetune_target_accuracy}")
        if self.finetune_max_epochs < 1:
            raise ValueError(f"finetune_max_epochs must be >= 1, got {self.finetune_max_epochs}")
        if self.finetune_schedule not in FINETUNE_SCHEDULES:
            raise ValueError(f"finetune_schedule must be one of {FINETUNE_SCHEDULES}, got {self.finetune_schedule!r}")
        if self.finetune_max_passes < 1:
            raise ValueError(f"finetune_max_passes must be >= 1, got {self.finetune_max_passes}")
        if not 0.0 < self.finetune_new_share <= 1.0:
            raise ValueError(f"finetune_new_share must lie in (0, 1], got {self.finetune_new_share}")
        if self.finetune_patience is not None and self.finetune_patience < 1:
            raise ValueError(f"finetune_patience must be None or >= 1, got {self.finetune_patience}")
        if self.margin < 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        if self.correction_share is not None and not 0.0 <= self.correction_share <= 1.0:
            raise ValueError(f"correction_share must be None or lie in [0, 1], got {self.correction_share}")
        if not (self.use_td or self.label_weight > 0 or (self.use_pseudo_labels and self.pseudo_label_weight > 0)):
            raise ValueError("The propagation phase has no loss term: enable use_td, label_weight or pseudo-labels")

    def finetune_parameters(self) -> list[th.nn.Parameter]:
        """The parameters the finetune phase trains."""
        raise NotImplementedError

    def finetune_step(self, indices: np.ndarray) -> FinetuneStep:
        """The loss on the labels at ``indices`` of the labeled buffer, and which of them the policy fits."""
        raise NotImplementedError

    def finetune_gradient_step(self, optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
        """One gradient step of ``loss`` with the phase's ``optimizer``."""
        raise NotImplementedError

    def finetune_phase(self) -> None:
        """Fit the policy to the labels alone, pass by pass (see the module's schedules), until the (weighted) share of
        labels fitted in a pass reaches ``finetune_target_accuracy``, the passes run out, or ``finetune_patience``
        passes bring no better accuracy."""
        labels = self.labeled_buffer
        n_new = len(labels) - min(self.n_finetuned_labels, len(labels))
        incremental = self.finetune_schedule == "incremental"
        if len(labels) == 0 or (incremental and n_new == 0):
            return
        start = time.perf_counter()
        optimizer = self.policy.optimizer_class(  # type: ignore[call-arg]
            self.finetune_parameters(), lr=self.finetune_learning_rate, **self.policy.optimizer_kwargs
        )
        max_passes = self.finetune_max_passes if incremental else self.finetune_max_epochs
        accuracy, best, since_best, passes, updates = 0.0, -1.0, 0, 0, 0
        losses: list[float] = []
        while passes < max_passes and accuracy < self.finetune_target_accuracy:
            passes += 1
            weight_fitted, weight_total, losses = 0.0, 0.0, []
            batches = self.finetune_new_label_batches() if incremental else labels.shuffled_batches(self.batch_size)
            for indices in batches:
                step = self.finetune_step(indices)
                weights = step.weights
                weight_fitted += float(step.fitted.sum() if weights is None else (step.fitted * weights).sum())
                weight_total += float(len(indices) if weights is None else weights.sum())
                losses.append(step.loss.item())
                self.finetune_gradient_step(optimizer, step.loss)
                updates += 1
            accuracy = weight_fitted / weight_total
            best, since_best = (accuracy, 0) if accuracy > best else (best, since_best + 1)
            if self.finetune_patience is not None and since_best >= self.finetune_patience:
                break
        self.n_finetune_updates += updates
        self.n_finetuned_labels = len(labels)
        self.logger.record("train/finetune_loss", float(np.mean(losses)))
        self.logger.record("train/finetune_accuracy", accuracy)
        self.logger.record("train/finetune_epochs" if not incremental else "train/finetune_passes", passes)
        self.logger.record("train/finetune_updates", updates)
        self.logger.record("train/finetune_new_labels", n_new)
        self.logger.record("train/finetune_seconds", time.perf_counter() - start)
        self.logger.record("train/finetune_n_updates", self.n_finetune_updates, exclude="tensorboard")

    def finetune_new_label_batches(self) -> Iterator[np.ndarray]:
        """One pass of the incremental schedule: every new label once, in shuffled chunks of
        ``ceil(finetune_new_share * batch_size)``, each chunk filled up to ``batch_size`` with older labels drawn
        uniformly with replacement; chunks of ``batch_size`` new labels when there are no older ones."""
        n_old = min(self.n_finetuned_labels, len(self.labeled_buffer))
        new = n_old + np.random.permutation(len(self.labeled_buffer) - n_old)
        chunk = max(1, math.ceil(self.finetune_new_share * self.batch_size)) if n_old > 0 else self.batch_size
        for begin in range(0, len(new), chunk):
            batch = new[begin : begin + chunk]
            if n_old > 0 and len(batch) < self.batch_size:
                batch = np.concatenate([batch, np.random.randint(0, n_old, size=self.batch_size - len(batch))])
            yield batch


__all__ = ["FINETUNE_SCHEDULES", "FinetunePhase", "FinetuneStep"]
