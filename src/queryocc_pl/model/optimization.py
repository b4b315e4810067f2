"""The optimisation recipe of ``QueryOccModule``: AdamW with the image backbone at its own
learning rate, a linear warm-up and a cosine decay to 0 at the last step (paper: 1e-4, 1e-6 for
the backbone, weight decay 1e-4, 6k warm-up steps)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn


def warmup_cosine(warmup_steps: int, total_steps: int) -> Callable[[int], float]:
    """The learning-rate factor of each optimiser step: ``(step + 1) / (warmup + 1)`` during the
    warm-up, then a cosine from 1 to 0 at ``total_steps``.

    Args:
        warmup_steps: linear warm-up steps, capped at ``total_steps - 1``.
        total_steps: optimiser steps of the run (at least 1).

    Returns:
        A plain function (``LambdaLR`` saves no state of a function in the checkpoint).
    """
    total = max(total_steps, 1)
    warmup = min(warmup_steps, max(total - 1, 0))

    def schedule(step: int) -> float:
        if step < warmup:
            return (step + 1) / (warmup + 1)
        progress = (step - warmup) / max(total - warmup, 1)
        return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))

    return schedule


def configure_adamw(
    backbone: nn.Module,
    parameters: Iterable[nn.Parameter],
    lr: float,
    encoder_lr: float,
    weight_decay: float,
    warmup_steps: int,
    total_steps: int,
) -> dict[str, Any]:
    """What ``configure_optimizers`` returns: AdamW over two groups, ``encoder`` (the trainable
    parameters of ``backbone``, at ``encoder_lr``) and ``rest`` (every other trainable one of
    ``parameters``, at ``lr``), stepped per optimiser step by :func:`warmup_cosine`."""
    encoder = [p for p in backbone.parameters() if p.requires_grad]
    encoder_ids = {id(p) for p in encoder}
    rest = [p for p in parameters if p.requires_grad and id(p) not in encoder_ids]
    optimizer = torch.optim.AdamW(
        [
            {"params": encoder, "lr": encoder_lr, "name": "encoder"},
            {"params": rest, "lr": lr, "name": "rest"},
        ],
        weight_decay=weight_decay,
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, warmup_cosine(warmup_steps, total_steps)
    )
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
