"""DINOv3 VFM features reduced by PCA (``queryocc-prep vfm --provider dinov3``).

Paper (sec. 4, training details): DINOv3 ViT-B features reduced to 16 dimensions "using a PCA
reduction matrix from a subset of the training data". Two passes:

1. **fit**: patch features of ``pca_samples`` images spread evenly over the run's images
   (``linspace`` over the list, so every scene of a split contributes), at most
   ``patches_per_image`` patches each (a seeded draw), are centred and decomposed by SVD in
   float64; the basis is stored once as ``<cache>/vfm/pca.npz`` (``mean (C,)``,
   ``components (d, C)``, ``explained_variance (d,)`` and the settings) and its SHA-256 is recorded
   in the manifest. Each component's sign is fixed (largest-magnitude loading positive) so the
   basis is reproducible.
2. **project**: every image's ``(h/16, w/16, C)`` patch tokens (prefix tokens dropped) are
   projected, ``(f - mean) @ components.T``, and stored float16 ``(h_p, w_p, d)`` at patch
   resolution. The input size is ``--input-size`` for images of its aspect and the image at
   about that many pixels otherwise (AV2's 4:3 and 3:4 cameras,
   :meth:`Dinov3FeatureProvider.image_input_hw`), so every map is its image uniformly downscaled.

A rerun reuses ``pca.npz`` (refusing one fitted with other settings) and skips finished images.

The model is timm's ``vit_base_patch16_dinov3.lvd1689m`` with ``dynamic_img_size=True``.
Weights come from a local file (``--weights``, via timm's ``pretrained_cfg_overlay=dict(file=...)``,
which also converts Meta's original checkpoint layout) or, without ``--weights``, from the user's
Hugging Face cache (``HF_HUB_OFFLINE=1`` never downloads).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import torch
from jaxtyping import Float, UInt8
from torch import Tensor
from tqdm import tqdm

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache, check_map_shape
from queryocc_pl.pseudolabels.images import ImageRecord, PrepError, read_record_rgb
from queryocc_pl.pseudolabels.runner import ProductSpec, RunStats, Shard, run_resumable

DINOV3_VERSION: Final[str] = "1"
DEFAULT_DINOV3_MODEL: Final[str] = "vit_base_patch16_dinov3.lvd1689m"
DEFAULT_VFM_INPUT_HW: Final[tuple[int, int]] = (448, 800)
DEFAULT_VFM_DIM: Final[int] = 16
DEFAULT_PCA_SAMPLES: Final[int] = 200
DEFAULT_PATCHES_PER_IMAGE: Final[int] = 1024
PCA_FILENAME: Final[str] = "pca.npz"
PCA_SEED: Final[int] = 0


def load_dinov3(
    model_name: str = DEFAULT_DINOV3_MODEL,
    weights: str | Path | None = None,
    model_kwargs: dict[str, Any] | None = None,
    device: str = "cpu",
) -> torch.nn.Module:
    """A timm DINOv3 ViT with weights from a local file or the user's hub cache.

    Args:
        model_name: timm name, optionally with a pretrained tag.
        weights: local ``.pth``/``.safetensors``; ``None`` reads the Hugging Face cache only.
        model_kwargs: extra ``timm.create_model`` arguments (e.g. a smaller ``depth`` in tests).
        device: where the model runs.

    Raises:
        PrepError: unknown model, missing weights file, or weights neither given nor cached.
    """
    import timm

    if not timm.is_model(model_name.split(".")[0]):
        raise PrepError(
            f"unknown timm model {model_name!r}; DINOv3 ViTs are {timm.list_models('*dinov3*')}"
        )
    kwargs: dict[str, Any] = {"num_classes": 0, "dynamic_img_size": True, **(model_kwargs or {})}
    if weights is not None:
        if not Path(weights).is_file():
            raise PrepError(
                f"DINOv3 weights file not found: {weights}. Download the checkpoint of "
                f"{model_name} (e.g. from https://huggingface.co/timm) and pass it with --weights FILE"
            )
        kwargs["pretrained_cfg_overlay"] = {"file": str(weights)}
    try:
        model = timm.create_model(model_name, pretrained=True, **kwargs)
    except Exception as err:  # timm raises several types for a missing hub file
        if weights is not None:
            raise PrepError(
                f"cannot load DINOv3 weights {weights} into {model_name}: {err}"
            ) from err
        raise PrepError(
            f"DINOv3 weights of {model_name} are not in the local Hugging Face cache (offline): "
            f"pass a local checkpoint with --weights FILE ({err.__class__.__name__}: {err})"
        ) from err
    return model.to(device).eval()


@dataclass(frozen=True)
class PcaBasis:
    """A PCA reduction ``(f - mean) @ components.T``.

    Attributes:
        mean: ``(C,)`` feature mean.
        components: ``(d, C)`` orthonormal rows, by decreasing variance.
        explained_variance: ``(d,)`` variance along each component.
        meta: the settings it was fitted with (model, input size, samples).
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    meta: dict[str, Any]

    @property
    def dim(self) -> int:
        return int(self.components.shape[0])

    def project(self, features: Float[np.ndarray, "*batch c"]) -> Float[np.ndarray, "*batch f"]:
        return (np.asarray(features, dtype=np.float64) - self.mean) @ self.components.T

    def to_bytes(self) -> bytes:
        buffer = io.BytesIO()
        np.savez(
            buffer,
            mean=self.mean,
            components=self.components,
            explained_variance=self.explained_variance,
            meta=np.array(json.dumps(self.meta, sort_keys=True)),
        )
        return buffer.getvalue()

    def save(self, path: Path) -> str:
        """Write atomically; returns the file's SHA-256."""
        data = self.to_bytes()
        atomic_write_bytes(path, data)
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def load(cls, path: Path) -> PcaBasis:
        try:
            with np.load(path, allow_pickle=False) as data:
                return cls(
                    data["mean"],
                    data["components"],
                    data["explained_variance"],
                    json.loads(str(data["meta"])),
                )
        except (OSError, KeyError, ValueError) as err:
            raise PrepError(f"{path}: not a PCA basis written by queryocc-prep ({err})") from err


def fit_pca(
    features: Float[np.ndarray, "pix c"], dim: int, meta: dict[str, Any] | None = None
) -> PcaBasis:
    """PCA of ``(n, C)`` features to ``dim`` components (float64 SVD, signs fixed)."""
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2 or not 1 <= dim <= min(x.shape):
        raise PrepError(
            f"fit_pca: need (n>=2, C) features and 1 <= dim <= min(n, C); got {x.shape}, dim={dim}"
        )
    mean = x.mean(axis=0)
    _, singular, vt = np.linalg.svd(x - mean, full_matrices=False)
    components = vt[:dim]
    signs = np.sign(components[np.arange(dim), np.abs(components).argmax(axis=1)])
    components = components * signs[:, None]
    variance = singular[:dim] ** 2 / (x.shape[0] - 1)
    return PcaBasis(mean, components, variance, dict(meta or {}))


def image_tensor(
    image_rgb: UInt8[np.ndarray, "h w 3"],
    input_hw: tuple[int, int],
    mean: Sequence[float],
    std: Sequence[float],
) -> Float[Tensor, "1 3 hi wi"]:
    """Resize (area) and normalise one RGB image for the ViT."""
    resized = cv2.resize(image_rgb, (input_hw[1], input_hw[0]), interpolation=cv2.INTER_AREA)
    tensor = torch.from_numpy(np.ascontiguousarray(resized)).permute(2, 0, 1).float() / 255.0
    tensor = (tensor - torch.tensor(mean).view(3, 1, 1)) / torch.tensor(std).view(3, 1, 1)
    return tensor.unsqueeze(0)


class Dinov3FeatureProvider:
    """Patch features of one image.

    Args:
        model: a timm ViT (``forward_features`` -> ``(1, prefix + h_p * w_p, C)``).
        dataroot: where the images are.
        input_hw: model input size, multiples of the patch size.
        device: where the model runs.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        dataroot: str | Path,
        input_hw: tuple[int, int] = DEFAULT_VFM_INPUT_HW,
        device: str = "cpu",
    ) -> None:
        patch = model.patch_embed.patch_size  # type: ignore[union-attr]
        self.patch_hw = (int(patch[0]), int(patch[1]))
        if input_hw[0] % self.patch_hw[0] or input_hw[1] % self.patch_hw[1]:
            raise PrepError(
                f"--input-size {input_hw} must be a multiple of the patch size {self.patch_hw}"
            )
        self.model = model
        self.dataroot = Path(dataroot)
        self.input_hw = input_hw
        self.device = device
        cfg = getattr(model, "pretrained_cfg", {}) or {}
        self.mean = tuple(cfg.get("mean", (0.485, 0.456, 0.406)))
        self.std = tuple(cfg.get("std", (0.229, 0.224, 0.225)))

    @property
    def feature_hw(self) -> tuple[int, int]:
        return self.input_hw[0] // self.patch_hw[0], self.input_hw[1] // self.patch_hw[1]

    def image_input_hw(self, image_hw: tuple[int, int]) -> tuple[int, int]:
        """The ViT input size of an ``image_hw`` image.

        ``input_hw`` when its patch grid is a uniform downscale of the image (what the cache's
        shape check accepts, :func:`check_map_shape`: nuScenes' and nuPlan's 16:9 images at the
        default 448x800); otherwise (AV2's 4:3 and portrait 3:4 cameras) the image scaled by one
        factor to about ``input_hw``'s pixel count, each side rounded to whole patches, so
        every camera costs about the same and its features line up with its pixels.
        """
        try:
            check_map_shape(self.dataroot, "vfm", self.feature_hw, image_hw)
            return self.input_hw
        except QueryOccInputError:
            pass
        factor = math.sqrt(self.input_hw[0] * self.input_hw[1] / (image_hw[0] * image_hw[1]))
        return (
            max(1, round(image_hw[0] * factor / self.patch_hw[0])) * self.patch_hw[0],
            max(1, round(image_hw[1] * factor / self.patch_hw[1])) * self.patch_hw[1],
        )

    @torch.no_grad()
    def features(self, record: ImageRecord) -> Float[np.ndarray, "hp wp c"]:
        image = read_record_rgb(self.dataroot, record)
        input_hw = self.image_input_hw((image.shape[0], image.shape[1]))
        x = image_tensor(image, input_hw, self.mean, self.std).to(self.device)
        tokens = self.model.forward_features(x)  # type: ignore[operator]
        prefix = int(getattr(self.model, "num_prefix_tokens", 0))
        h_p, w_p = input_hw[0] // self.patch_hw[0], input_hw[1] // self.patch_hw[1]
        patches = tokens[0, prefix:]
        if patches.shape[0] != h_p * w_p:
            raise PrepError(f"ViT returned {patches.shape[0]} patch tokens, expected {h_p} x {w_p}")
        return patches.reshape(h_p, w_p, -1).float().cpu().numpy()


def pca_subset(num_images: int, pca_samples: int) -> list[int]:
    """Indices of ``pca_samples`` images spread evenly over ``num_images`` (all if fewer)."""
    if pca_samples < 1:
        raise PrepError(f"--pca-samples must be >= 1, got {pca_samples}")
    if num_images <= pca_samples:
        return list(range(num_images))
    return sorted({int(np.rint(i)) for i in np.linspace(0, num_images - 1, pca_samples)})


def prepare_vfm(
    cache: PseudoLabelCache,
    images: Sequence[ImageRecord],
    provider: Dinov3FeatureProvider,
    model_name: str,
    dim: int = DEFAULT_VFM_DIM,
    pca_samples: int = DEFAULT_PCA_SAMPLES,
    patches_per_image: int = DEFAULT_PATCHES_PER_IMAGE,
    overwrite: bool = False,
    progress: bool = True,
    shard: Shard | None = None,
) -> RunStats:
    """Fit (or reuse) the PCA basis, then write every image's reduced features to the cache.

    With ``shard`` (one of N concurrent processes on one cache, ``queryocc-prep vfm --shard``)
    the basis is fitted once, by the first shard, over the same image subset as an unsharded run
    (``images`` is the whole list); each shard then writes its share of the features.
    """
    pca_path = cache.root / "vfm" / PCA_FILENAME
    meta = {
        "model": model_name,
        "input_hw": list(provider.input_hw),
        "dim": dim,
        "pca_samples": pca_samples,
        "patches_per_image": patches_per_image,
        "seed": PCA_SEED,
    }
    # Sharded: the first shard to take the manifest lock fits the basis (from the same
    # deterministic subset an unsharded run uses) and the others load it.
    with cache.locked() if shard is not None else contextlib.nullcontext():
        # unsharded --overwrite refits; a shard reuses a basis of these parameters (every shard
        # would fit the same one), so only the first shard of an --overwrite run refits
        refit = (overwrite and shard is None) or not pca_path.is_file()
        if not refit:
            basis = PcaBasis.load(pca_path)
            if basis.meta != meta:
                if not overwrite:
                    raise PrepError(
                        f"{pca_path} was fitted with {basis.meta}, not {meta}; use another --out "
                        "or --overwrite"
                    )
                refit = True
        if refit:
            basis = _fit_basis(images, provider, meta, progress)
            basis.save(pca_path)
        digest = hashlib.sha256(pca_path.read_bytes()).hexdigest()

    spec = ProductSpec(
        "vfm",
        "dinov3",
        DINOV3_VERSION,
        {**meta, "pca_file": f"vfm/{PCA_FILENAME}", "pca_sha256": digest},
    )

    def process(record: ImageRecord) -> None:
        cache.write_vfm(record.rel, basis.project(provider.features(record)))

    return run_resumable(
        cache,
        [spec],
        list(images),
        lambda r: cache.has("vfm", r.rel),
        process,
        overwrite=overwrite,
        desc="vfm dinov3",
        progress=progress,
        shard=shard,
    )


def _fit_basis(
    images: Sequence[ImageRecord],
    provider: Dinov3FeatureProvider,
    meta: dict[str, Any],
    progress: bool,
) -> PcaBasis:
    """The PCA basis of ``meta["patches_per_image"]`` patches of each image of the subset."""
    rng = np.random.default_rng(PCA_SEED)
    samples = []
    subset = pca_subset(len(images), meta["pca_samples"])
    for i in tqdm(subset, desc="vfm pca fit", unit="image", disable=not progress):
        feats = provider.features(images[i])
        flat = feats.reshape(-1, feats.shape[-1])
        if flat.shape[0] > meta["patches_per_image"]:
            chosen = rng.choice(flat.shape[0], meta["patches_per_image"], replace=False)
            flat = flat[np.sort(chosen)]
        samples.append(flat)
    return fit_pca(np.concatenate(samples), meta["dim"], meta)
