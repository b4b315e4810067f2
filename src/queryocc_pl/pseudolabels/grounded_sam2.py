"""GroundedSAM 2 semantic pseudo-labels (``queryocc-prep semantics --provider grounded_sam2``).

The supplement's pseudo-label source table (tab:samversion_ablation) compares GroundedSAM v1 with
v2: "GroundedSAMv2 provides slightly higher-quality masks". Grounded-SAM-2 keeps Grounding DINO
for the boxes and replaces SAM by SAM 2, and so does this provider: the prompts, GroundingDINO
call, thresholds (0.20 / 0.20) and the resolution rule (the highest-scoring box's mask wins,
unknown where no mask) are v1's (:class:`~queryocc_pl.pseudolabels.grounded_sam.GroundedSamProvider`,
whose ``detect`` this class inherits); only :meth:`GroundedSam2Provider.segment` differs, one SAM 2
mask per box (``SAM2ImagePredictor.predict(box=..., multimask_output=False)``, fp32).

Needs the ``sam2`` package (``pip install 'queryocc-pl[grounded-sam2]'``, i.e. ``sam2`` from PyPI,
Meta's SAM 2.1 release) and the ``groundingdino`` package as v1, and local files: the SAM 2
checkpoint (``sam2.1_hiera_large.pt``), its config name inside the ``sam2`` package
(``configs/sam2.1/sam2.1_hiera_l.yaml``, the default) and v1's GroundingDINO config and weights.
"""

from __future__ import annotations

import importlib.resources
import importlib.util
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
from jaxtyping import Bool, Float, UInt8

from queryocc_pl.pseudolabels.grounded_sam import (
    BOX_THRESHOLD,
    TEXT_THRESHOLD,
    GroundedSamProvider,
    check_grounding_dino_files,
    check_grounding_dino_package,
    require_file,
)
from queryocc_pl.pseudolabels.images import PrepError

GROUNDED_SAM2_VERSION: Final[str] = "1"
#: the SAM 2.1 large model, as Grounded-SAM-2's demos use it
DEFAULT_SAM2_CONFIG: Final[str] = "configs/sam2.1/sam2.1_hiera_l.yaml"
SAM2_DOWNLOAD: Final[str] = (
    "Download sam2.1_hiera_large.pt from "
    "https://dl.fbaipublicfiles.com/segment_anything_2/092824/sam2.1_hiera_large.pt (or "
    "https://huggingface.co/facebook/sam2.1-hiera-large) and pass it with --sam2-checkpoint FILE "
    "(another size with its config: --sam2-config configs/sam2.1/sam2.1_hiera_{t,s,b+}.yaml)"
)


def _sam2_configs() -> list[str]:
    root = importlib.resources.files("sam2")
    return sorted(
        f"configs/{folder.name}/{entry.name}"
        for folder in (root / "configs").iterdir()
        if folder.is_dir() and not folder.name.endswith("_training")
        for entry in folder.iterdir()
        if entry.name.endswith(".yaml")
    )


def check_grounded_sam2(
    dino_config: str | Path | None,
    dino_weights: str | Path | None,
    sam2_checkpoint: str | Path | None,
    sam2_config: str = DEFAULT_SAM2_CONFIG,
) -> tuple[Path, Path, Path]:
    """Check packages, files and the SAM 2 config name before anything is loaded.

    Returns:
        The GroundingDINO config, its weights and the SAM 2 checkpoint.

    Raises:
        PrepError: naming the missing package (and how to install it), the flag of a missing file
            (and where to get it) or an unknown ``--sam2-config`` (and the known ones).
    """
    if importlib.util.find_spec("sam2") is None:
        raise PrepError(
            "GroundedSAM 2 needs the sam2 package (SAM 2.1): `pip install 'queryocc-pl[grounded-sam2]'` "
            "(or `pip install sam2`)"
        )
    checkpoint = require_file(sam2_checkpoint, "SAM 2 checkpoint", SAM2_DOWNLOAD)
    known = _sam2_configs()
    if sam2_config not in known:
        raise PrepError(
            f"--sam2-config {sam2_config!r} is not a config of the sam2 package; expected one of "
            f"{known}"
        )
    check_grounding_dino_package("GroundedSAM 2")
    config, dino = check_grounding_dino_files(dino_config, dino_weights)
    return config, dino, checkpoint


def load_sam2(
    config: str, checkpoint: Path, device: str, overrides: Sequence[str] = ()
) -> torch.nn.Module:
    """The SAM 2 model of ``config`` (a name in the sam2 package) with ``checkpoint``'s weights.

    ``overrides`` are Hydra overrides of the config (``++model.image_size=512``); the checkpoint
    must match the overridden model.

    Raises:
        PrepError: naming ``--sam2-checkpoint`` when it does not hold that model's weights.
    """
    from sam2.build_sam import build_sam2

    try:
        return build_sam2(
            config, str(checkpoint), device=device, hydra_overrides_extra=list(overrides)
        )
    except (RuntimeError, KeyError, OSError) as err:  # build_sam2 logs the keys, raises bare
        raise PrepError(
            f"--sam2-checkpoint {checkpoint}: not a SAM 2 checkpoint of --sam2-config {config} "
            f"({type(err).__name__}: {err}). {SAM2_DOWNLOAD}"
        ) from err


class GroundedSam2Provider(GroundedSamProvider):
    """GroundingDINO + SAM 2 labels of one image (v1's rules; see the module docstring).

    Args:
        dino_config, dino_weights: GroundingDINO files (as v1).
        sam2_checkpoint: SAM 2 weights (``sam2.1_hiera_large.pt``).
        dataroot: where the images are.
        sam2_config: the checkpoint's config name in the ``sam2`` package.
        sam2_overrides: Hydra overrides of that config (tests build a small model this way).
        scale: stored resolution relative to the image, in (0, 1].
        device: where both models run.
        phrases: prompt phrases (default the whole vocabulary).
    """

    def __init__(
        self,
        dino_config: str | Path | None,
        dino_weights: str | Path | None,
        sam2_checkpoint: str | Path | None,
        dataroot: str | Path,
        sam2_config: str = DEFAULT_SAM2_CONFIG,
        sam2_overrides: Sequence[str] = (),
        scale: float = 1.0,
        device: str = "cpu",
        phrases: Sequence[str] | None = None,
    ) -> None:
        config, dino, checkpoint = check_grounded_sam2(
            dino_config, dino_weights, sam2_checkpoint, sam2_config
        )
        from sam2.sam2_image_predictor import SAM2ImagePredictor

        self._init_detector(config, dino, dataroot, scale, device, phrases)
        model = load_sam2(sam2_config, checkpoint, device, sam2_overrides)
        self.predictor = SAM2ImagePredictor(model)
        self.sam2_config = sam2_config
        self.sam2_overrides = list(sam2_overrides)

    @property
    def parameters(self) -> dict[str, Any]:
        return {
            "phrases": self.phrases,
            "box_threshold": BOX_THRESHOLD,
            "text_threshold": TEXT_THRESHOLD,
            "sam2_config": self.sam2_config,
            "sam2_overrides": self.sam2_overrides,
            "scale": self.scale,
        }

    @torch.no_grad()
    def segment(
        self, image_rgb: UInt8[np.ndarray, "h w 3"], boxes_xyxy: Float[np.ndarray, "det 4"]
    ) -> Bool[np.ndarray, "det h w"]:
        """SAM 2's mask of each box (pixels, ``x0, y0, x1, y1``) on the image."""
        h, w = image_rgb.shape[:2]
        self.predictor.set_image(image_rgb)
        masks, _, _ = self.predictor.predict(
            point_coords=None,
            point_labels=None,
            box=np.asarray(boxes_xyxy, dtype=np.float32),
            multimask_output=False,
        )
        # (k, 1, h, w) for several boxes, (1, h, w) for one: one mask per box either way
        return np.asarray(masks).reshape(len(boxes_xyxy), -1, h, w)[:, 0] > 0.5
