"""Writing pictures: atomic PNG files (a crash never leaves half a picture behind).

Files get the mode ``0o666 & ~umask`` (see :mod:`queryocc_pl.atomic_io`).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from queryocc_pl.atomic_io import atomic_write_bytes


def write_png(path: str | Path, picture: np.ndarray) -> Path:
    """Write an ``(h, w, 3)`` uint8 RGB picture to ``path`` (parents created), atomically."""
    picture = np.asarray(picture)
    if picture.ndim != 3 or picture.shape[2] != 3 or picture.dtype != np.uint8:
        raise ValueError(
            f"write_png {path}: expected (h, w, 3) uint8, got {picture.shape} {picture.dtype}"
        )
    buffer = io.BytesIO()
    Image.fromarray(picture).save(buffer, format="PNG")
    return atomic_write_bytes(path, buffer.getvalue())
