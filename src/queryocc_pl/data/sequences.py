"""Keyframes grouped into time-ordered sequences (nuScenes scenes, AV2 and nuPlan logs).

Every index keeps, per sequence, the indices of its keyframes in time order, and each keyframe
its position in that list; a temporal neighbour is a step along it that stays inside.
"""

from __future__ import annotations


def step_in_sequence(sequence: list[int], position: int, offset: int) -> int | None:
    """The keyframe index ``offset`` steps from ``position`` in ``sequence``, or None past
    either end of the sequence."""
    j = position + offset
    return sequence[j] if 0 <= j < len(sequence) else None
