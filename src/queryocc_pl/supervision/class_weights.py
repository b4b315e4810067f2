"""Log-frequency class weights of the semantic loss (supplement: "log-frequency class weighting").

The paper names the scheme but not its formula; we use the standard one of ENet (Paszke et al.,
2016), used by many occupancy works for the same purpose:

    w_c = 1 / ln(c + f_c),    f_c = class share in [0, 1],    c = 1.02,

then normalised to mean 1 over the 15 classes so the semantic term keeps the scale that
``lambda_sem`` was tuned for. Why this form: it is monotone in frequency but grows only
logarithmically, so a class at 0.02 % gets ~17x the weight of the 38 % class (not 1900x as with
inverse frequency), and ``c`` bounds the largest weight at ``1 / ln(1.02)`` ~ 50 before
normalisation, which keeps the loss stable on the rare classes (bicycle, motorcycle).

Frequencies are the supplement's tables (``classes.class_frequencies``), renormalised to sum to 1
(the printed percentages are rounded). The union source uses the lidar table (supplement).
"""

from __future__ import annotations

import math
from typing import Final, Literal

import torch
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.classes import NUM_TRAIN_CLASSES, class_frequencies

ClassWeighting = Literal["pseudo", "lidar", "none"]
ENET_C: Final[float] = 1.02


def log_frequency_weights(
    frequencies: tuple[float, ...] | list[float], c: float = ENET_C, normalise: bool = True
) -> Float[Tensor, " n_classes"]:
    """ENet weights ``1 / ln(c + f)`` of class frequencies (any scale; renormalised to shares).

    Raises:
        ValueError: on negative frequencies, an all-zero table, or ``c <= 1``.
    """
    if c <= 1.0:
        raise ValueError(f"log_frequency_weights: c must be > 1 (ln(c) > 0), got {c}")
    freq = torch.tensor(frequencies, dtype=torch.float64)
    if freq.ndim != 1 or bool((freq < 0).any()) or not float(freq.sum()) > 0:
        raise ValueError(
            f"log_frequency_weights: expected non-negative frequencies, got {frequencies}"
        )
    share = freq / freq.sum()
    weights = 1.0 / torch.log(c + share)
    if normalise:
        weights = weights / weights.mean()
    return weights.float()


def class_weights(source: ClassWeighting = "pseudo") -> Float[Tensor, " 15"]:
    """Semantic loss weights for the 15 trained classes, by supervision source.

    Args:
        source: ``"pseudo"`` (camera-only), ``"lidar"`` (lidar and union trainings) or ``"none"``
            (all ones).
    """
    if source == "none":
        return torch.ones(NUM_TRAIN_CLASSES)
    if source not in ("pseudo", "lidar"):
        raise ValueError(
            f"class_weights: source must be 'pseudo', 'lidar' or 'none', got {source!r}"
        )
    return log_frequency_weights(class_frequencies(source))


#: The largest possible un-normalised weight, ``1 / ln(c)`` (a class of frequency 0).
MAX_RAW_WEIGHT: Final[float] = 1.0 / math.log(ENET_C)
