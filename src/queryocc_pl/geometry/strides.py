"""Feature strides: input pixels per image-feature cell, shared by the encoder and the depth targets.

The network's encoder (``encoder.feature_stride``) and the supervision's depth targets
(``supervision.depth_stride``) must use the same stride; both read it from here.
"""

from __future__ import annotations

from typing import Final

#: The paper's stride: one feature cell per 16 x 16 input pixels.
DEFAULT_FEATURE_STRIDE: Final[int] = 16
#: Feature strides the encoder supports (16, or 8 for a denser frustum at small inputs).
FEATURE_STRIDES: Final[tuple[int, ...]] = (8, 16)
