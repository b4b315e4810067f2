import math

import pytest
import torch

from queryocc_pl.classes import TRAIN_CLASS_NAMES, class_frequencies
from queryocc_pl.supervision.class_weights import class_weights, log_frequency_weights


def _enet(source: str, name: str) -> float:
    """w_c = 1 / ln(1.02 + f_c), f as a share, normalised to mean 1, by hand."""
    freq = class_frequencies(source)
    total = sum(freq)
    raw = [1.0 / math.log(1.02 + f / total) for f in freq]
    return raw[TRAIN_CLASS_NAMES.index(name)] / (sum(raw) / len(raw))


@pytest.mark.parametrize(
    ("source", "name", "value"),
    [
        ("lidar", "bicycle", 1.7660),
        ("lidar", "driveable_surface", 0.1051),
        ("pseudo", "trailer", 1.7174),
        ("pseudo", "manmade", 0.1115),
    ],
)
def test_exact_values(source: str, name: str, value: float) -> None:
    weights = class_weights(source)  # type: ignore[arg-type]
    got = weights[TRAIN_CLASS_NAMES.index(name)].item()
    assert got == pytest.approx(_enet(source, name), rel=1e-6)
    assert got == pytest.approx(value, abs=1e-4)


@pytest.mark.parametrize("source", ["lidar", "pseudo"])
def test_rare_classes_weigh_more(source: str) -> None:
    weights = class_weights(source)  # type: ignore[arg-type]
    freq = torch.tensor(class_frequencies(source))
    assert weights.shape == (15,)
    assert weights.mean().item() == pytest.approx(1.0, abs=1e-6)
    order = freq.argsort()
    assert (weights[order].diff() <= 0).all()  # monotone: rarer -> larger
    assert weights.argmax().item() == freq.argmin().item()


def test_none_weights_are_ones() -> None:
    assert torch.equal(class_weights("none"), torch.ones(15))


@pytest.mark.usefixtures("hand_checks")
def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="source must be"):
        class_weights("union")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="c must be > 1"):
        log_frequency_weights([1.0, 2.0], c=1.0)
    with pytest.raises(ValueError, match="non-negative"):
        log_frequency_weights([1.0, -2.0])
