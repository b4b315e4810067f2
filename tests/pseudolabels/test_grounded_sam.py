from __future__ import annotations

import numpy as np
import pytest

from queryocc_pl.classes import GROUNDED_SAM_PROMPTS, TRAIN_CLASS_NAMES
from queryocc_pl.cli.prep import main
from queryocc_pl.pseudolabels import grounded_sam as gsam
from queryocc_pl.pseudolabels.images import PrepError

from .conftest import SAMPLE_ROOT, VERSION


def _reference_labels(masks: np.ndarray, scores: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Plain loop: per pixel, the first of the highest-scoring covering masks."""
    k, h, w = masks.shape
    out = np.full((h, w), 255, dtype=np.uint8)
    for r in range(h):
        for c in range(w):
            best = None
            for i in range(k):
                if masks[i, r, c] and (best is None or scores[i] > scores[best]):
                    best = i
            if best is not None:
                out[r, c] = ids[best]
    return out


def test_prompt_table_covers_the_vocabulary() -> None:
    assert len(gsam.PROMPT_TO_TRAIN_ID) == sum(len(v) for v in GROUNDED_SAM_PROMPTS.values()) == 39
    assert gsam.phrase_to_train_id("traffic-cone") == gsam.phrase_to_train_id(" Traffic cone ") == 7
    assert gsam.phrase_to_train_id("sedan") == TRAIN_CLASS_NAMES.index("car") == 3
    assert gsam.phrase_to_train_id("billboard") == TRAIN_CLASS_NAMES.index("manmade") == 13
    assert gsam.phrase_to_train_id("tractor") == TRAIN_CLASS_NAMES.index("truck") == 9
    assert gsam.phrase_to_train_id("sky") is None
    assert gsam.prompt_phrases()[:3] == ["barricade", "barrier", "traffic cone"]


def test_highest_score_wins_and_uncovered_pixels_are_unknown() -> None:
    masks = np.zeros((3, 2, 4), dtype=bool)
    masks[0, :, :3] = True  # car, 0.5
    masks[1, :, 1:] = True  # pedestrian, 0.9
    masks[2, 0, 2] = True  # bus, 0.9 (tie with the pedestrian: the earlier one wins)
    labels = gsam.resolve_labels(masks, np.array([0.5, 0.9, 0.9]), np.array([3, 6, 2]))
    assert labels.tolist() == [[3, 6, 6, 6], [3, 6, 6, 6]]
    rng = np.random.default_rng(1)
    masks = rng.random((5, 6, 7)) < 0.3
    scores, ids = rng.random(5), rng.integers(0, 15, 5)
    np.testing.assert_array_equal(
        gsam.resolve_labels(masks, scores, ids), _reference_labels(masks, scores, ids)
    )
    assert (
        gsam.resolve_labels(np.zeros((0, 2, 2), bool), np.zeros(0), np.zeros(0)).tolist()
        == [[255, 255]] * 2
    )


@pytest.mark.usefixtures("hand_checks")
def test_detection_counts_that_disagree_are_an_error() -> None:
    masks = np.zeros((5, 6, 7), dtype=bool)
    with pytest.raises(ValueError, match="disagree"):
        gsam.resolve_labels(masks, np.zeros(2), np.zeros(5, dtype=np.int64))


def test_missing_packages_and_files_are_clear_errors(tmp_path, monkeypatch, capsys) -> None:
    argv = [
        "semantics",
        "--provider",
        "grounded_sam",
        "--dataroot",
        str(SAMPLE_ROOT),
        "--version",
        VERSION,
    ]
    assert main([*argv, "--out", str(tmp_path / "c"), "--no-progress"]) == 2
    assert "groundingdino package" in capsys.readouterr().err
    real_find_spec = gsam.importlib.util.find_spec
    monkeypatch.setattr(
        gsam.importlib.util,
        "find_spec",
        lambda n: object() if n == "groundingdino" else real_find_spec(n),
    )
    with pytest.raises(PrepError, match="segment_anything package"):
        gsam.check_grounded_sam(None, None, None)
    monkeypatch.setattr(gsam.importlib.util, "find_spec", lambda n: object())
    config = tmp_path / "GroundingDINO_SwinB_cfg.py"
    config.write_text("")
    with pytest.raises(PrepError, match="GroundingDINO config not found"):
        gsam.check_grounded_sam(tmp_path / "x.py", None, None)
    with pytest.raises(PrepError, match=r"groundingdino_swinb_cogcoor\.pth"):
        gsam.check_grounded_sam(config, None, None)
    with pytest.raises(PrepError, match=r"sam_vit_h_4b8939\.pth"):
        gsam.check_grounded_sam(config, config, tmp_path / "sam.pth")
