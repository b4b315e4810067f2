"""The non-finite-loss policy of training: a step whose loss is not finite on any rank is
skipped on every rank (no update, no momentum, no weight decay), counted, and after
``max_steps`` consecutive ones training aborts with :class:`NonFiniteLossError`."""

from __future__ import annotations

import logging
from typing import Any

import torch

log = logging.getLogger(__name__)


class NonFiniteLossError(RuntimeError):
    """Too many consecutive training steps had a non-finite loss."""


class NonFiniteSteps:
    """The count of consecutive non-finite training steps and the skip of the current one.

    Args:
        max_steps: abort after this many consecutive non-finite losses.

    Attributes:
        streak: consecutive non-finite steps so far (saved in the checkpoint by the module, so
            an exact resume continues it).
        skip_step: the current step's gradients are to be dropped before the optimiser step.
    """

    def __init__(self, max_steps: int) -> None:
        self.max_steps = max_steps
        self.streak = 0
        self.skip_step = False

    @staticmethod
    def finite_everywhere(finite: bool, trainer: Any | None, device: torch.device) -> bool:
        """Whether the loss is finite on every rank (``finite`` is this rank's).

        ops/DDP: a rank that skipped its backward would leave the others waiting in the
        gradient all-reduce forever, so every rank skips when one loss is non-finite.
        """
        if trainer is not None and trainer.world_size > 1:
            bad = torch.tensor(0.0 if finite else 1.0, device=device)
            return float(trainer.strategy.reduce(bad, reduce_op="sum")) == 0.0
        return finite

    def count(self) -> int:
        """Count a non-finite step; the streak so far."""
        self.streak += 1
        return self.streak

    def skip(self, step: int, tokens: list[str], finite_here: bool) -> None:
        """Warn about the counted step and mark it to be skipped by the optimiser.

        Raises:
            NonFiniteLossError: after ``max_steps`` consecutive non-finite steps.
        """
        log.warning(
            "non-finite loss at step %d (this rank's tokens %s, finite here: %s); the step "
            "is skipped on every rank",
            step,
            tokens,
            finite_here,
        )
        if self.streak >= self.max_steps:
            raise NonFiniteLossError(
                f"{self.streak} consecutive non-finite losses (last tokens {tokens}); "
                "aborting. Check the data or lower the learning rate."
            )
        # Lightning refuses a None step under DDP; the module returns an exact zero over every
        # trainable parameter (each gets a zero gradient, the all-reduce runs), and
        # drop_gradients then drops them so that the optimiser skips the step
        self.skip_step = True

    def drop_gradients(self, optimizer: torch.optim.Optimizer) -> None:
        """A skipped step: no gradient at all, so the optimiser leaves every parameter and its
        state untouched."""
        if self.skip_step:
            optimizer.zero_grad(set_to_none=True)
            self.skip_step = False
