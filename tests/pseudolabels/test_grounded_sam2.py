"""``queryocc-prep semantics --provider grounded_sam2``: v1's detections and labelling rules with
SAM 2 masks; a tiny randomly initialised SAM 2 (no download) writes a real cache entry."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from queryocc_pl.cli.prep import main
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.pseudolabels import grounded_sam as gsam
from queryocc_pl.pseudolabels.images import PrepError, scaled_size

from .conftest import SAMPLE_ROOT, VERSION

HAS_SAM2 = importlib.util.find_spec("sam2") is not None
TINY_CONFIG = "configs/sam2.1/sam2.1_hiera_t.yaml"
#: a 5-block Hiera (one global-attention block) instead of hiera_t's 12: ~18M random weights
TINY_OVERRIDES = [
    "++model.image_encoder.trunk.stages=[1,1,2,1]",
    "++model.image_encoder.trunk.global_att_blocks=[3]",
    "++model.memory_attention.num_layers=1",
]
#: the stand-in detector's answer: (x0, y0, x1, y1) px, score, trained id
DETECTIONS = [
    ((100.0, 400.0, 900.0, 880.0), 0.40, 3),  # car
    ((600.0, 300.0, 1500.0, 850.0), 0.75, 6),  # pedestrian, overlapping the car, higher score
    ((0.0, 600.0, 1599.0, 899.0), 0.40, 10),  # driveable surface, ties with the car
]


def _painted_reference(masks: np.ndarray, scores: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Painter's algorithm: masks painted in ascending score (ties: later index first), so the
    highest score, then the earliest detection, is on top; 255 where nothing is painted."""
    out = np.full(masks.shape[1:], 255, dtype=np.uint8)
    for i in sorted(range(len(scores)), key=lambda i: (scores[i], -i)):
        out[masks[i]] = ids[i]
    return out


def _stand_in_detect(self, record):
    """GroundingDINO's place: the image and fixed boxes (the rest of the provider is real)."""
    image = np.asarray(Image.open(self.dataroot / record.camera.filename).convert("RGB"))
    boxes = np.array([d[0] for d in DETECTIONS], dtype=np.float64)
    scores = np.array([d[1] for d in DETECTIONS], dtype=np.float64)
    return image, boxes, scores, np.array([d[2] for d in DETECTIONS], dtype=np.int64)


@pytest.fixture
def grounding_dino_stand_in(monkeypatch, tmp_path: Path) -> tuple[Path, Path]:
    """groundingdino "installed" and its two files present; detection is the stand-in."""
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        gsam.importlib.util,
        "find_spec",
        lambda n, *a: object() if n == "groundingdino" else real_find_spec(n, *a),
    )
    monkeypatch.setattr(gsam, "load_grounding_dino", lambda config, weights, device: None)
    monkeypatch.setattr(gsam.GroundedSamProvider, "detect", _stand_in_detect)
    config, weights = tmp_path / "GroundingDINO_SwinB_cfg.py", tmp_path / "dino.pth"
    config.write_text("")
    weights.write_bytes(b"")
    return config, weights


def _tiny_sam2(tmp_path: Path) -> Path:
    from sam2.build_sam import build_sam2

    torch.manual_seed(0)
    model = build_sam2(TINY_CONFIG, None, device="cpu", hydra_overrides_extra=TINY_OVERRIDES)
    path = tmp_path / "sam2_tiny_random.pt"
    torch.save({"model": model.state_dict()}, path)
    return path


@pytest.mark.skipif(not HAS_SAM2, reason="the sam2 package (extra grounded-sam2) is not installed")
def test_tiny_sam2_writes_a_semantics_entry_by_v1_rules(tmp_path, grounding_dino_stand_in) -> None:
    from sam2.build_sam import build_sam2
    from sam2.sam2_image_predictor import SAM2ImagePredictor

    dino_config, dino_weights = grounding_dino_stand_in
    checkpoint = _tiny_sam2(tmp_path)
    out = tmp_path / "cache"
    argv = ["semantics", "--provider", "grounded_sam2", "--dataroot", str(SAMPLE_ROOT)]
    argv += ["--version", VERSION, "--out", str(out), "--limit", "1", "--scale", "0.5"]
    argv += ["--grounding-dino-config", str(dino_config), "--grounding-dino-weights"]
    argv += [str(dino_weights), "--sam2-checkpoint", str(checkpoint), "--sam2-config"]
    argv += [TINY_CONFIG, "--device", "cpu", "--no-progress"]
    for override in TINY_OVERRIDES:
        argv += ["--sam2-override", override]
    assert main(argv) == 0
    cache = PseudoLabelCache(out)
    entries = sorted(p for p in (out / "semantics").rglob("*") if p.is_file())
    assert len(entries) == 1
    # the reference: the same weights through SAM 2's own predictor, resolved by a painter
    model = build_sam2(
        TINY_CONFIG, str(checkpoint), device="cpu", hydra_overrides_extra=TINY_OVERRIDES
    )
    predictor = SAM2ImagePredictor(model)
    filename = entries[0].relative_to(out / "semantics").as_posix()
    filename = filename.removesuffix(".shuffled.npy")  # the image path: the cache key
    image = np.asarray(Image.open(SAMPLE_ROOT / filename).convert("RGB"))
    predictor.set_image(image)
    boxes = np.array([d[0] for d in DETECTIONS], dtype=np.float32)
    masks, _, _ = predictor.predict(box=boxes, multimask_output=False)
    masks = masks[:, 0] > 0.5
    assert 0 < masks.mean() < 1  # random weights still give masks of some pixels
    scores = np.array([d[1] for d in DETECTIONS])
    ids = np.array([d[2] for d in DETECTIONS], dtype=np.uint8)
    reference = _painted_reference(masks, scores, ids)
    h, w = scaled_size(*image.shape[:2], 0.5)
    reference = cv2.resize(reference, (w, h), interpolation=cv2.INTER_NEAREST)
    labels = cache.read_semantics(filename)
    np.testing.assert_array_equal(labels, reference)
    assert len(np.unique(labels)) > 1


@pytest.mark.skipif(not HAS_SAM2, reason="the sam2 package (extra grounded-sam2) is not installed")
def test_unknown_config_and_foreign_checkpoint_are_clear_errors(
    tmp_path, grounding_dino_stand_in, capsys
) -> None:
    from queryocc_pl.pseudolabels.grounded_sam2 import GroundedSam2Provider, check_grounded_sam2

    dino_config, dino_weights = grounding_dino_stand_in
    junk = tmp_path / "junk.pt"
    torch.save({"model": {"not": torch.zeros(1)}}, junk)
    with pytest.raises(PrepError, match=r"--sam2-config 'configs/sam3\.yaml' is not a config"):
        check_grounded_sam2(dino_config, dino_weights, junk, "configs/sam3.yaml")
    with pytest.raises(PrepError, match=r"--sam2-checkpoint .*junk\.pt: not a SAM 2 checkpoint"):
        GroundedSam2Provider(dino_config, dino_weights, junk, SAMPLE_ROOT, sam2_config=TINY_CONFIG)
    with pytest.raises(PrepError, match="GroundingDINO weights not found"):
        check_grounded_sam2(dino_config, tmp_path / "none.pth", junk, TINY_CONFIG)


def test_segment_takes_one_mask_per_box_from_the_predictor() -> None:
    """The SAM 2 predictor's (k, 1, h, w) / (1, h, w) outputs, with a stand-in predictor."""
    from queryocc_pl.pseudolabels.grounded_sam2 import GroundedSam2Provider

    class Predictor:
        def set_image(self, image):
            self.hw = image.shape[:2]

        def predict(self, point_coords, point_labels, box, multimask_output):
            assert point_coords is None
            assert not multimask_output
            masks = np.zeros((len(box), 1, *self.hw), dtype=np.float32)
            for i, (x0, y0, x1, y1) in enumerate(box.astype(int)):
                masks[i, 0, y0:y1, x0:x1] = 1.0
            return (masks[:, 0] if len(box) == 1 else masks), None, None

    provider = object.__new__(GroundedSam2Provider)
    provider.predictor = Predictor()
    image = np.zeros((6, 8, 3), dtype=np.uint8)
    masks = provider.segment(image, np.array([[1.0, 1.0, 4.0, 3.0], [2.0, 0.0, 8.0, 6.0]]))
    assert masks.shape == (2, 6, 8)
    assert masks.dtype == bool
    assert masks[0].sum() == 6
    assert masks[1].sum() == 36
    (one,) = provider.segment(image, np.array([[0.0, 0.0, 2.0, 2.0]]))
    assert one.sum() == 4


def test_missing_sam2_checkpoint_exits_2(tmp_path, capsys) -> None:
    """``queryocc-prep``'s ``main`` in-process (the console script's process and exit status:
    tests/cli/test_exit_status.py)."""
    argv = ["semantics", "--provider", "grounded_sam2", "--dataroot", str(SAMPLE_ROOT)]
    argv += ["--version", VERSION, "--out", str(tmp_path / "c"), "--no-progress"]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    if HAS_SAM2:
        assert "SAM 2 checkpoint not found" in err
        assert "--sam2-checkpoint FILE" in err
        assert "sam2.1_hiera_large.pt" in err
    else:
        assert "sam2 package" in err
    assert not (tmp_path / "c" / "semantics").exists()
