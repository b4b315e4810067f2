"""Metric3D v2 depth (``queryocc-prep depth --provider metric3d``), fully offline.

The model is built from a local clone of https://github.com/YvanYin/Metric3D through
``torch.hub.load(repo_dir, model, source="local", pretrain=False)`` and its weights are loaded
from a local file, so nothing is downloaded at run time. The pre- and post-processing follow what
Metric3D's ``hubconf.py`` documents (its ``__main__`` example), re-implemented here:

1. resize keeping the aspect ratio so the image fits the model input (``(616, 1064)`` for the
   ViT models, ``(544, 1216)`` for ConvNeXt): ``s = min(H_in / h, W_in / w)``, new size
   ``(int(h s), int(w s))``, bilinear;
2. pad to the input size, half on each side (the odd pixel at the bottom/right), with the
   normalisation mean ``(123.675, 116.28, 103.53)`` (so padding normalises to 0);
3. normalise RGB with that mean and std ``(58.395, 57.12, 57.375)``;
4. the output is depth in the *canonical camera* (focal 1000 px): crop the padding back, resize
   bilinearly to the stored resolution, and rescale to metric with the focal of the *resized*
   image, ``depth_m = depth_canonical * fx * s / 1000``; clamp to ``[0, 300]`` m.

Weights: the ``metric_depth_vit_{small,large,giant2}_800k.pth`` files of
https://huggingface.co/JUGGHM/Metric3D (their state dict is under ``model_state_dict``).
The Metric3D code itself needs ``mmengine`` (or ``mmcv``) and ``timm``.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Float, UInt8
from torch import Tensor

from queryocc_pl.pseudolabels.images import ImageRecord, PrepError, read_record_rgb, scaled_size

METRIC3D_VERSION: Final[str] = "1"
#: hub entry point -> model input size (h, w), from Metric3D's hubconf.
METRIC3D_INPUT_HW: Final[dict[str, tuple[int, int]]] = {
    "metric3d_vit_small": (616, 1064),
    "metric3d_vit_large": (616, 1064),
    "metric3d_vit_giant2": (616, 1064),
    "metric3d_convnext_tiny": (544, 1216),
    "metric3d_convnext_large": (544, 1216),
}
METRIC3D_WEIGHTS: Final[dict[str, str]] = {
    "metric3d_vit_small": "metric_depth_vit_small_800k.pth",
    "metric3d_vit_large": "metric_depth_vit_large_800k.pth",
    "metric3d_vit_giant2": "metric_depth_vit_giant2_800k.pth",
    "metric3d_convnext_tiny": "convtiny_hourglass_v1.pth",
    "metric3d_convnext_large": "convlarge_hourglass_0.3_150_step750k_v1.1.pth",
}
CANONICAL_FOCAL_PX: Final[float] = 1000.0
RGB_MEAN: Final[tuple[float, float, float]] = (123.675, 116.28, 103.53)
RGB_STD: Final[tuple[float, float, float]] = (58.395, 57.12, 57.375)
MAX_DEPTH_M: Final[float] = 300.0


@dataclass(frozen=True)
class Letterbox:
    """Where a resized image sits inside the padded model input.

    Attributes:
        scale: resize factor ``s`` applied to both axes.
        resized_hw: ``(h, w)`` after the resize.
        pad: ``(top, bottom, left, right)`` padding in px.
    """

    scale: float
    resized_hw: tuple[int, int]
    pad: tuple[int, int, int, int]

    @property
    def input_hw(self) -> tuple[int, int]:
        top, bottom, left, right = self.pad
        return self.resized_hw[0] + top + bottom, self.resized_hw[1] + left + right


def letterbox(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> Letterbox:
    """The aspect-keeping resize and centred padding of an ``image_hw`` image to ``input_hw``."""
    h, w = image_hw
    scale = min(input_hw[0] / h, input_hw[1] / w)
    resized = (int(h * scale), int(w * scale))
    pad_h, pad_w = input_hw[0] - resized[0], input_hw[1] - resized[1]
    return Letterbox(
        scale, resized, (pad_h // 2, pad_h - pad_h // 2, pad_w // 2, pad_w - pad_w // 2)
    )


def preprocess(image_rgb: UInt8[np.ndarray, "h w 3"], box: Letterbox) -> Float[Tensor, "1 3 hi wi"]:
    """Resize, pad with the mean and normalise one RGB image for Metric3D."""
    # In float32, so the padding is exactly the mean (0 after normalising); on uint8 it would
    # round to (124, 116, 104).
    resized = cv2.resize(
        image_rgb.astype(np.float32),
        (box.resized_hw[1], box.resized_hw[0]),
        interpolation=cv2.INTER_LINEAR,
    )
    top, bottom, left, right = box.pad
    padded = cv2.copyMakeBorder(
        resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=list(RGB_MEAN)
    )
    tensor = torch.from_numpy(np.ascontiguousarray(padded)).permute(2, 0, 1)
    mean = torch.tensor(RGB_MEAN).view(3, 1, 1)
    std = torch.tensor(RGB_STD).view(3, 1, 1)
    return ((tensor - mean) / std).unsqueeze(0)


def postprocess(
    canonical_depth: Float[Tensor, "*batch hi wi"],
    box: Letterbox,
    fx_px: float,
    out_hw: tuple[int, int],
) -> Float[np.ndarray, "h w"]:
    """Canonical-camera depth of the padded input -> metric z-depth at ``out_hw`` (float32, m).

    Args:
        canonical_depth: the model's ``(H_in, W_in)`` depth for the canonical focal of 1000 px,
            with or without singleton leading dims (squeezed).
        box: the letterbox used by :func:`preprocess`.
        fx_px: focal length of the *original* image; the resized image's is ``fx * scale``.
        out_hw: stored resolution.
    """
    depth = canonical_depth.detach().float().squeeze()
    if tuple(depth.shape) != box.input_hw:
        raise ValueError(f"Metric3D output is {tuple(depth.shape)}, expected {box.input_hw}")
    top, bottom, left, right = box.pad
    depth = depth[top : depth.shape[0] - bottom, left : depth.shape[1] - right]
    depth = F.interpolate(depth[None, None], size=out_hw, mode="bilinear", align_corners=False)[
        0, 0
    ]
    depth = depth * (fx_px * box.scale / CANONICAL_FOCAL_PX)
    return depth.clamp(0.0, MAX_DEPTH_M).cpu().numpy().astype(np.float32)


def has_package(name: str) -> bool:
    """Whether ``name`` is importable (without importing it)."""
    return importlib.util.find_spec(name) is not None


def load_metric3d(
    model_name: str,
    weights: str | Path | None,
    repo_dir: str | Path | None,
    device: str = "cpu",
) -> torch.nn.Module:
    """Build Metric3D from a local clone and load a local weights file.

    Raises:
        PrepError: unknown model, missing weights file, missing clone, missing ``mmengine``, or
            a weights file that matches none of the model's parameters.
    """
    if model_name not in METRIC3D_INPUT_HW:
        raise PrepError(
            f"unknown Metric3D model {model_name!r}; expected one of {sorted(METRIC3D_INPUT_HW)}"
        )
    expected = METRIC3D_WEIGHTS[model_name]
    if weights is None or not Path(weights).is_file():
        raise PrepError(
            f"Metric3D weights file not found: {weights!r}. Download {expected} from "
            f"https://huggingface.co/JUGGHM/Metric3D and pass it with --weights FILE"
        )
    if repo_dir is None or not (Path(repo_dir) / "hubconf.py").is_file():
        raise PrepError(
            f"Metric3D code not found: {repo_dir!r} has no hubconf.py. Run "
            "`git clone https://github.com/YvanYin/Metric3D` and pass the folder with --repo DIR"
        )
    if not (has_package("mmengine") or has_package("mmcv")):
        raise PrepError("Metric3D needs mmengine: `pip install mmengine` (or mmcv)")
    model = torch.hub.load(str(repo_dir), model_name, source="local", pretrain=False)
    try:
        checkpoint = torch.load(weights, map_location="cpu", weights_only=True)
    except Exception as err:  # a corrupt or foreign file: say which
        raise PrepError(f"cannot read Metric3D weights {weights}: {err}") from err
    state = checkpoint.get("model_state_dict", checkpoint) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict):
        raise PrepError(f"{weights}: expected a state dict (or one under 'model_state_dict')")
    result = model.load_state_dict(state, strict=False)
    if len(result.missing_keys) == len(model.state_dict()):
        raise PrepError(f"{weights}: none of its tensors match {model_name}; wrong --model?")
    return model.to(device).eval()


class Metric3DDepthProvider:
    """Metric depth of one image with a loaded Metric3D model.

    Args:
        model: a module with Metric3D's ``inference({"input": x}) -> (depth, confidence, dict)``.
        model_name: for the input size.
        dataroot: where the images are.
        scale: stored resolution relative to the image, in (0, 1].
        device: where the model runs.
    """

    def __init__(
        self,
        model: Any,
        model_name: str,
        dataroot: str | Path,
        scale: float = 1.0,
        device: str = "cpu",
    ) -> None:
        self.model = model
        self.model_name = model_name
        self.input_hw = METRIC3D_INPUT_HW[model_name]
        self.dataroot = Path(dataroot)
        self.scale = scale
        self.device = device

    @property
    def parameters(self) -> dict[str, Any]:
        return {"model": self.model_name, "input_hw": list(self.input_hw), "scale": self.scale}

    @torch.no_grad()
    def predict(
        self, image_rgb: UInt8[np.ndarray, "h w 3"], fx_px: float, out_hw: tuple[int, int]
    ) -> Float[np.ndarray, "ho wo"]:
        """Metric z-depth (float32, m) of one RGB image at ``out_hw``."""
        box = letterbox(image_rgb.shape[:2], self.input_hw)
        pred = self.model.inference({"input": preprocess(image_rgb, box).to(self.device)})[0]
        return postprocess(pred, box, fx_px, out_hw)

    def __call__(self, record: ImageRecord) -> Float[np.ndarray, "h w"]:
        cam = record.camera
        image = read_record_rgb(self.dataroot, record)
        return self.predict(
            image, float(cam.intrinsics[0, 0]), scaled_size(*image.shape[:2], self.scale)
        )
