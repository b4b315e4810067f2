"""``EvalTally``: one rank's count of evaluated and unreadable samples in one stage, and
``gather_tallies``, its sum over ranks."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch


@dataclass
class EvalTally:
    """One rank's count of one evaluation stage (``val``, ``test``, ``predict``) in this epoch.

    Attributes:
        num_samples: samples evaluated (fed to the metrics) or, in predict, written.
        bad_tokens: samples left out because their files could not be read
            (``on_bad_sample: skip``; the collate lists them in ``bad_tokens``).
        lidarseg_samples: samples scored by the lidar-segmentation metrics.
        tokens: in predict, the samples a file was written for (``predict_report.json``'s
            ``tokens``); unused in val/test.
    """

    num_samples: int = 0
    bad_tokens: list[str] = field(default_factory=list)
    lidarseg_samples: int = 0
    tokens: list[str] = field(default_factory=list)


def gather_tallies(tally: EvalTally) -> EvalTally:
    """``tally`` summed over ranks (token lists concatenated and sorted); a collective that
    every rank must call.

    One ``all_gather_object`` when ``torch.distributed`` runs more than one process, so a rank
    whose share was empty or all unreadable still takes part.
    """
    local = (tally.num_samples, list(tally.bad_tokens), tally.lidarseg_samples, list(tally.tokens))
    parts: list[Any] = [local]
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        parts = [None] * dist.get_world_size()
        dist.all_gather_object(parts, local)
    return EvalTally(
        num_samples=sum(int(n) for n, _, _, _ in parts),
        bad_tokens=sorted(t for _, bad, _, _ in parts for t in bad),
        lidarseg_samples=sum(int(n) for _, _, n, _ in parts),
        tokens=sorted(t for _, _, _, written in parts for t in written),
    )
