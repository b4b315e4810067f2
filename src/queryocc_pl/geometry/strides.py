"""Feature strides: input pixels per image-feature cell, shared by the encoder and the depth targets.

The network's encoder (``encoder.feature_stride``) and the supervision's depth targets
(``supervision.depth_stride``) must use the same stride; both read it from here, and
:func:`check_feature_stride` is the one check of the pair and of the image size (the CLI runs it
on the parsed config before anything is built, ``QueryOccModule.setup`` on the model and the
datamodule of a Python-API run, before the first batch).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from queryocc_pl.errors import ConfigError

#: The paper's stride: one feature cell per 16 x 16 input pixels.
DEFAULT_FEATURE_STRIDE: Final[int] = 16
#: Feature strides the encoder supports (16, or 8 for a denser frustum at small inputs).
FEATURE_STRIDES: Final[tuple[int, ...]] = (8, 16)


def check_feature_stride(
    feature_stride: int,
    image_size: Sequence[int] | None,
    depth_stride: int | None,
    feature_key: str,
    where: str,
) -> None:
    """Raise :class:`~queryocc_pl.errors.ConfigError` naming both keys when the encoder's stride
    does not fit one datamodule's settings.

    Args:
        feature_stride: the encoder's ``feature_stride`` (pixels per feature cell).
        image_size: the datamodule's ``image_size`` ``(h, w)`` in pixels; ``None``: not checked.
        depth_stride: its ``supervision.depth_stride``; ``None``: not checked.
        feature_key: the encoder stride's key in the messages.
        where: the datamodule's key prefix in the messages (``data.init_args``).

    Raises:
        ConfigError: ``h`` or ``w`` not divisible by ``max(feature_stride, 16)`` (the backbone's
            stride-32 stage is upsampled onto the stride-16 map, so 16 divides every size), or
            ``depth_stride != feature_stride``.
    """
    divisor = max(feature_stride, DEFAULT_FEATURE_STRIDE)
    if image_size is not None and (image_size[0] % divisor or image_size[1] % divisor):
        fitting = [image_size[0] // divisor * divisor, image_size[1] // divisor * divisor]
        raise ConfigError(
            f"{where}.image_size {list(image_size)} (h, w) is not divisible by {divisor}: the "
            f"encoder ({feature_key} {feature_stride}) needs h and w divisible by "
            f"{divisor}; e.g. {fitting}"
        )
    if depth_stride is not None and depth_stride != feature_stride:
        raise ConfigError(
            f"{where}.supervision.depth_stride {depth_stride} differs from {feature_key} "
            f"{feature_stride}: the depth targets must have the encoder's feature cells"
        )
