"""GroundedSAM semantic pseudo-labels (``queryocc-prep semantics --provider grounded_sam``).

GroundingDINO detects boxes for each text prompt of the supplement's vocabulary
(``classes.GROUNDED_SAM_PROMPTS``, the same as GaussianFlowOcc's), SAM turns each box into a mask,
and the masks are resolved to one trained id per pixel.

Prompting follows GaussianFlowOcc's default ("separate") mode: one GroundingDINO call per prompt
phrase (``-`` written as a space, e.g. "traffic cone"), box and text thresholds 0.20, so each
detection's class is the class of the phrase that was asked for.

Resolution rule (also GaussianFlowOcc's): **the mask of the highest-scoring box wins** at every
pixel it covers (the score is GroundingDINO's box logit); on equal scores the earlier detection
wins (prompt order, then detection order); pixels covered by no mask are 255 = unknown.
GaussianFlowOcc also prompts "sky" (background) and "other_flat" phrases; the paper's table has
neither, and both would be unknown (255) for our 15 classes, so they are left out.

Needs the ``groundingdino`` and ``segment_anything`` packages and three local files: the
GroundingDINO config (``GroundingDINO_SwinB_cfg.py``) and weights (``groundingdino_swinb_cogcoor.pth``)
and the SAM weights (``sam_vit_h_4b8939.pth``).

GroundingDINO reads each image file by path (``groundingdino.util.inference.load_image``), so a
rig-log camera recorded through a distorting lens is refused
(:func:`~queryocc_pl.pseudolabels.images.refuse_distorted`): its labels would not line up with the
undistorted image the datasets read. GroundedSAM 2 shares :meth:`GroundedSamProvider.detect`.

The steps are methods of :class:`GroundedSamProvider` (:meth:`~GroundedSamProvider.detect`: boxes,
scores and ids; :meth:`~GroundedSamProvider.segment`: one mask per box), so GroundedSAM 2
(:mod:`queryocc_pl.pseudolabels.grounded_sam2`) replaces only the segmenter.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import torch
from jaxtyping import Bool, Float, Int, Real, UInt8

from queryocc_pl.classes import GROUNDED_SAM_PROMPTS, TRAIN_CLASS_NAMES
from queryocc_pl.formats.pseudolabel_cache import UNKNOWN_SEMANTIC
from queryocc_pl.pseudolabels.images import (
    ImageRecord,
    PrepError,
    refuse_distorted,
    scaled_size,
)

GROUNDED_SAM_VERSION: Final[str] = "1"
BOX_THRESHOLD: Final[float] = 0.20
TEXT_THRESHOLD: Final[float] = 0.20
SAM_MODEL_TYPES: Final[tuple[str, ...]] = ("vit_h", "vit_l", "vit_b")


def normalise_phrase(phrase: str) -> str:
    """Lower-case, trimmed, ``-`` as a space: how GroundingDINO is prompted and answers."""
    return " ".join(phrase.lower().replace("-", " ").split())


#: Prompt phrase (normalised) -> trained id, in the vocabulary's order.
PROMPT_TO_TRAIN_ID: Final[dict[str, int]] = {
    normalise_phrase(phrase): TRAIN_CLASS_NAMES.index(name)
    for name, phrases in GROUNDED_SAM_PROMPTS.items()
    for phrase in phrases
}


def prompt_phrases() -> list[str]:
    """All prompt phrases (normalised) in vocabulary order: one GroundingDINO caption each."""
    return list(PROMPT_TO_TRAIN_ID)


def phrase_to_train_id(phrase: str) -> int | None:
    """Trained id of a prompt phrase, or ``None`` for a phrase outside the vocabulary."""
    return PROMPT_TO_TRAIN_ID.get(normalise_phrase(phrase))


def resolve_labels(
    masks: Bool[np.ndarray, "det h w"],
    scores: Float[np.ndarray, " det"],
    train_ids: Real[np.ndarray, " det"],  # no detections: np.array([]) is float64
) -> UInt8[np.ndarray, "h w"]:
    """Per-pixel trained id: the highest-scoring mask covering the pixel wins, else 255.

    Args:
        masks: ``(k, h, w)`` boolean masks, one per detection.
        scores: ``(k,)`` detection scores.
        train_ids: ``(k,)`` trained id of each detection.
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3 or len(scores) != len(masks) or len(train_ids) != len(masks):
        raise ValueError(
            f"resolve_labels: masks {masks.shape}, scores {np.shape(scores)} and train_ids "
            f"{np.shape(train_ids)} disagree; expected (k, h, w), (k,), (k,)"
        )
    if len(masks) == 0:
        return np.full(masks.shape[1:], UNKNOWN_SEMANTIC, dtype=np.uint8)
    scored = np.where(masks, np.asarray(scores, dtype=np.float64)[:, None, None], -np.inf)
    best = scored.argmax(axis=0)  # first maximum on ties
    labels = np.asarray(train_ids, dtype=np.uint8)[best]
    labels[~masks.any(axis=0)] = UNKNOWN_SEMANTIC
    return labels


def require_file(path: str | Path | None, what: str, hint: str) -> Path:
    """``path`` as a :class:`Path` if it is a file, else a :class:`PrepError` with ``hint``."""
    if path is None or not Path(path).is_file():
        raise PrepError(f"{what} not found: {path!r}. {hint}")
    return Path(path)


def check_grounding_dino_package(tool: str = "GroundedSAM") -> None:
    """Raise a :class:`PrepError` saying how to install groundingdino when it is missing."""
    if importlib.util.find_spec("groundingdino") is None:
        raise PrepError(
            f"{tool} needs the groundingdino package: "
            "`pip install git+https://github.com/IDEA-Research/GroundingDINO.git`"
        )


def check_grounding_dino_files(
    dino_config: str | Path | None, dino_weights: str | Path | None
) -> tuple[Path, Path]:
    """The GroundingDINO config and weights, or a :class:`PrepError` naming the flag."""
    config = require_file(
        dino_config,
        "GroundingDINO config",
        "Pass GroundingDINO_SwinB_cfg.py (groundingdino/config/ in the GroundingDINO repo) "
        "with --grounding-dino-config FILE",
    )
    dino = require_file(
        dino_weights,
        "GroundingDINO weights",
        "Download groundingdino_swinb_cogcoor.pth from https://huggingface.co/ShilongLiu/GroundingDINO "
        "and pass it with --grounding-dino-weights FILE",
    )
    return config, dino


def check_grounded_sam(
    dino_config: str | Path | None,
    dino_weights: str | Path | None,
    sam_weights: str | Path | None,
) -> tuple[Path, Path, Path]:
    """Check packages and files before anything is loaded.

    Raises:
        PrepError: naming the missing package (and how to install it) or file (and where from).
    """
    check_grounding_dino_package()
    if importlib.util.find_spec("segment_anything") is None:
        raise PrepError(
            "GroundedSAM needs the segment_anything package: "
            "`pip install git+https://github.com/facebookresearch/segment-anything.git`"
        )
    config, dino = check_grounding_dino_files(dino_config, dino_weights)
    sam = require_file(
        sam_weights,
        "SAM weights",
        "Download sam_vit_h_4b8939.pth from https://dl.fbaipublicfiles.com/segment_anything/ "
        "and pass it with --sam-weights FILE",
    )
    return config, dino, sam


def load_grounding_dino(config: Path, weights: Path, device: str) -> Any:
    """The GroundingDINO model of ``config`` with ``weights`` (groundingdino's loader)."""
    from groundingdino.util.inference import load_model

    return load_model(str(config), str(weights), device=device)


class GroundedSamProvider:
    """GroundingDINO + SAM labels of one image (see the module docstring for the rules).

    Args:
        dino_config, dino_weights, sam_weights: local files (checked by :func:`check_grounded_sam`).
        dataroot: where the images are.
        sam_type: SAM variant of ``sam_weights`` (``vit_h`` for ``sam_vit_h_4b8939.pth``).
        scale: stored resolution relative to the image, in (0, 1].
        device: where both models run.
        phrases: prompt phrases (default the whole vocabulary).
    """

    def __init__(
        self,
        dino_config: str | Path | None,
        dino_weights: str | Path | None,
        sam_weights: str | Path | None,
        dataroot: str | Path,
        sam_type: str = "vit_h",
        scale: float = 1.0,
        device: str = "cpu",
        phrases: Sequence[str] | None = None,
    ) -> None:
        config, dino, sam = check_grounded_sam(dino_config, dino_weights, sam_weights)
        if sam_type not in SAM_MODEL_TYPES:
            raise PrepError(f"unknown SAM type {sam_type!r}; expected one of {SAM_MODEL_TYPES}")
        from segment_anything import SamPredictor, sam_model_registry

        self._init_detector(config, dino, dataroot, scale, device, phrases)
        self.sam = SamPredictor(sam_model_registry[sam_type](checkpoint=str(sam)).to(device))
        self.sam_type = sam_type

    def _init_detector(
        self,
        config: Path,
        dino: Path,
        dataroot: str | Path,
        scale: float,
        device: str,
        phrases: Sequence[str] | None,
    ) -> None:
        """GroundingDINO, the prompt phrases and where the images are (shared with v2)."""
        self.phrases = [normalise_phrase(p) for p in (phrases or prompt_phrases())]
        unknown = [p for p in self.phrases if p not in PROMPT_TO_TRAIN_ID]
        if unknown:
            raise PrepError(f"prompt phrases outside the vocabulary: {unknown}")
        self.dino = load_grounding_dino(config, dino, device)
        self.dataroot = Path(dataroot)
        self.scale = scale
        self.device = device

    @property
    def parameters(self) -> dict[str, Any]:
        return {
            "phrases": self.phrases,
            "box_threshold": BOX_THRESHOLD,
            "text_threshold": TEXT_THRESHOLD,
            "sam_type": self.sam_type,
            "scale": self.scale,
        }

    @torch.no_grad()
    def detect(
        self, record: ImageRecord
    ) -> tuple[
        UInt8[np.ndarray, "h w 3"],
        Float[np.ndarray, "det 4"],
        Float[np.ndarray, " det"],
        Int[np.ndarray, " det"],
    ]:
        """The image (RGB) and GroundingDINO's detections of every prompt phrase: ``(k, 4)``
        boxes ``x0, y0, x1, y1`` in pixels, ``(k,)`` scores (box logits) and trained ids."""
        from groundingdino.util import box_ops
        from groundingdino.util.inference import load_image, predict

        # GroundingDINO decodes the file itself: a distorted rig camera cannot be labelled here
        refuse_distorted([record], "grounded_sam")
        image_rgb, image = load_image(str(self.dataroot / record.camera.filename))
        h, w = image_rgb.shape[:2]
        boxes, scores, ids = [], [], []
        for phrase in self.phrases:
            found, logits, answers = predict(
                model=self.dino,
                image=image,
                caption=phrase,
                box_threshold=BOX_THRESHOLD,
                text_threshold=TEXT_THRESHOLD,
                device=self.device,
            )
            for box, logit, answer in zip(found, logits, answers, strict=True):
                if answer.strip():  # an empty answer matched no prompt token
                    boxes.append(box)
                    scores.append(float(logit))
                    ids.append(PROMPT_TO_TRAIN_ID[phrase])
        if not boxes:
            return image_rgb, np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)
        boxes_xyxy = box_ops.box_cxcywh_to_xyxy(torch.stack(boxes)) * torch.tensor([w, h, w, h])
        return (
            image_rgb,
            boxes_xyxy.double().numpy(),
            np.array(scores, dtype=np.float64),
            np.array(ids, dtype=np.int64),
        )

    @torch.no_grad()
    def segment(
        self, image_rgb: UInt8[np.ndarray, "h w 3"], boxes_xyxy: Float[np.ndarray, "det 4"]
    ) -> Bool[np.ndarray, "det h w"]:
        """SAM's mask of each box (pixels, ``x0, y0, x1, y1``) on the image."""
        h, w = image_rgb.shape[:2]
        self.sam.set_image(image_rgb)
        boxes = torch.as_tensor(boxes_xyxy, dtype=torch.float32)
        transformed = self.sam.transform.apply_boxes_torch(boxes, (h, w)).to(self.device)
        masks, _, _ = self.sam.predict_torch(
            point_coords=None, point_labels=None, boxes=transformed, multimask_output=False
        )
        return masks[:, 0].cpu().numpy().astype(bool)

    def __call__(self, record: ImageRecord) -> UInt8[np.ndarray, "h w"]:
        """The image's labels: detect, segment each box, resolve (the module's rule), resize."""
        image_rgb, boxes_xyxy, scores, ids = self.detect(record)
        h, w = image_rgb.shape[:2]
        out_hw = scaled_size(h, w, self.scale)
        if len(boxes_xyxy) == 0:
            return np.full(out_hw, UNKNOWN_SEMANTIC, dtype=np.uint8)
        labels = resolve_labels(self.segment(image_rgb, boxes_xyxy), scores, ids)
        if out_hw != (h, w):
            labels = cv2.resize(labels, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_NEAREST)
        return labels
