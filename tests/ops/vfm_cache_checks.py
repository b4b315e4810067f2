"""A dataset's VFM targets come from the pseudo-label cache: each camera's entries replaced by
one constant vector, every target of a rebuilt sample is its camera's vector, at the same points."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def assert_vfm_targets_from_cache(
    sample: Any, cache: Any, cameras: Sequence[Any], rebuild: Callable[[], Any], dim: int = 4
) -> None:
    """``sample`` (of a dataset reading ``cache``) has ``dim``-wide VFM targets; after each of
    ``cameras``' entries is overwritten by the constant ``i + 1``, ``rebuild()`` (the same sample
    read again) has the same mask and targets equal to those constants, at least 3 of them."""
    assert sample.vfm is not None
    assert sample.vfm_mask is not None
    mask = sample.vfm_mask.numpy()
    assert sample.vfm.shape[-1] == dim
    assert mask.sum() > 100
    for i, cam in enumerate(cameras):
        shape = cache.read_vfm(cam.filename).shape
        cache.write_vfm(cam.filename, np.full(shape, float(i + 1), dtype=np.float32))
    replaced = rebuild()
    np.testing.assert_array_equal(replaced.vfm_mask.numpy(), mask)
    targets = replaced.vfm.numpy()[mask]
    np.testing.assert_allclose(targets, np.round(targets[:, :1]).repeat(dim, axis=1), atol=1e-5)
    used = set(np.round(targets[:, 0]).astype(int).tolist())
    assert used <= set(range(1, len(cameras) + 1)), used
    assert len(used) >= 3, used
    assert not np.allclose(targets, sample.vfm.numpy()[mask])
