"""Writing pictures: atomic PNG files (a crash never leaves half a picture behind)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image


def write_png(path: str | Path, picture: np.ndarray) -> Path:
    """Write an ``(h, w, 3)`` uint8 RGB picture to ``path`` (parents created), atomically."""
    picture = np.asarray(picture)
    if picture.ndim != 3 or picture.shape[2] != 3 or picture.dtype != np.uint8:
        raise ValueError(
            f"write_png {path}: expected (h, w, 3) uint8, got {picture.shape} {picture.dtype}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(picture).save(tmp, format="PNG")
    os.replace(tmp, path)
    return path
