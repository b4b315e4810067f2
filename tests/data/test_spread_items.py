"""spread_items: quick-run keyframe limits cover every scene of a split."""

from __future__ import annotations

import pytest

from queryocc_pl.data.base_datamodule import spread_items


def test_limit_spreads_over_scenes() -> None:
    # 4 scenes of 10 keyframes, indexed scene by scene: 8 items take 2 from every scene
    items = spread_items(40, 8)
    assert items == [0, 5, 10, 15, 20, 25, 30, 35]
    assert sorted({i // 10 for i in items}) == [0, 1, 2, 3]


def test_no_limit_or_large_limit_keeps_everything() -> None:
    assert spread_items(7, None) is None
    assert spread_items(7, 7) == list(range(7))
    assert spread_items(7, 100) == list(range(7))


def test_uneven_limit_is_sorted_and_unique() -> None:
    items = spread_items(10, 3)
    assert items == [0, 3, 6]


def test_bad_limit_raises() -> None:
    with pytest.raises(ValueError, match="max_"):
        spread_items(10, 0)
