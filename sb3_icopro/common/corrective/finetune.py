"""ICoPro's finetune phase, shared by ICoPro and ICoProSAC: fit the labels alone until they are fitted well enough.

:class:`FinetunePhase` runs the loop, with a fresh optimizer each phase (as in the reference); each family gives
one step of it (:meth:`FinetunePhase.finetune_step`: the loss on a batch of labels and which labels the policy
fits) and its gradient step. It also holds and checks the parameters of ICoPro's phases that both share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_icopro.common.corrective.base import CorrectiveAlgorithm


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
        """Fit the policy to the labels alone, epoch by epoch, until the (weighted) share of labels fitted reaches
        ``finetune_target_accuracy`` or ``finetune_max_epochs`` have run."""
        labels = self.labeled_buffer
        if len(labels) == 0:
            return
        optimizer = self.policy.optimizer_class(  # type: ignore[call-arg]
            self.finetune_parameters(), lr=self.finetune_learning_rate, **self.policy.optimizer_kwargs
        )
        accuracy, epoch = 0.0, 0
        losses: list[float] = []
        while epoch < self.finetune_max_epochs and accuracy < self.finetune_target_accuracy:
            epoch += 1
            weight_fitted, weight_total, losses = 0.0, 0.0, []
            for indices in labels.shuffled_batches(self.batch_size):
                step = self.finetune_step(indices)
                weights = step.weights
                weight_fitted += float(step.fitted.sum() if weights is None else (step.fitted * weights).sum())
                weight_total += float(len(indices) if weights is None else weights.sum())
                losses.append(step.loss.item())
                self.finetune_gradient_step(optimizer, step.loss)
                self.n_finetune_updates += 1
            accuracy = weight_fitted / weight_total
        self.logger.record("train/finetune_loss", float(np.mean(losses)))
        self.logger.record("train/finetune_accuracy", accuracy)
        self.logger.record("train/finetune_epochs", epoch)
        self.logger.record("train/finetune_n_updates", self.n_finetune_updates, exclude="tensorboard")


__all__ = ["FinetunePhase", "FinetuneStep"]
