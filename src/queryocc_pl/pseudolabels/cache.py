"""The on-disk pseudo-label cache: one folder per dataset, keyed by the image's relative path.

Layout (``rel`` is the image path relative to the dataset root, e.g.
``samples/CAM_FRONT/n015-...jpg``)::

    <root>/manifest.json            format, version, dataset and one entry per product
    <root>/depth/<rel>.npy          float16 (h, w) metric z-depth in metres, 0 = no depth
    <root>/semantics/<rel>.png      uint8 (h, w) trained class id 0..14, 255 = unknown
    <root>/vfm/<rel>.npy            float16 (h, w, d) VFM features (e.g. PCA-16 DINOv3)

A product may be stored at a lower resolution than its image; readers return the stored array
and consumers scale intrinsics by ``stored / image`` size. Every write is atomic (temp file in the
same folder, then ``os.replace``), so a killed job never leaves a truncated entry, and a rerun can
skip entries that exist.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np

CACHE_FORMAT: Final[str] = "queryocc-pseudolabels"
CACHE_VERSION: Final[int] = 1
UNKNOWN_SEMANTIC: Final[int] = 255
PRODUCTS: Final[dict[str, str]] = {"depth": ".npy", "semantics": ".png", "vfm": ".npy"}


class PseudoLabelMissingError(FileNotFoundError):
    """A pseudo-label entry that the configuration needs is not in the cache."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class PseudoLabelCache:
    """Reader and writer of one dataset's pseudo-label cache.

    Args:
        root: the cache folder of one dataset.
        dataset: dataset name recorded in (and checked against) the manifest.
    """

    def __init__(self, root: str | os.PathLike[str], dataset: str | None = None) -> None:
        self.root = Path(root)
        self.dataset = dataset

    # ------------------------------------------------------------------ paths and manifest
    def path(self, product: str, rel: str) -> Path:
        if product not in PRODUCTS:
            raise ValueError(
                f"unknown pseudo-label product {product!r}; expected one of {sorted(PRODUCTS)}"
            )
        rel_path = Path(rel)
        if rel_path.is_absolute() or ".." in rel_path.parts:
            raise ValueError(f"pseudo-label key must be a relative image path, got {rel!r}")
        return self.root / product / (rel + PRODUCTS[product])

    def has(self, product: str, rel: str) -> bool:
        return self.path(product, rel).is_file()

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def manifest(self) -> dict[str, Any]:
        """The manifest, or an empty one for a new cache; a foreign or newer file raises."""
        if not self.manifest_path.is_file():
            return {
                "format": CACHE_FORMAT,
                "version": CACHE_VERSION,
                "dataset": self.dataset,
                "products": {},
            }
        try:
            manifest = json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{self.manifest_path}: not valid JSON ({err})") from err
        if manifest.get("format") != CACHE_FORMAT or manifest.get("version", 0) > CACHE_VERSION:
            raise ValueError(
                f"{self.manifest_path}: not a {CACHE_FORMAT} v<={CACHE_VERSION} manifest "
                f"(format={manifest.get('format')!r}, version={manifest.get('version')!r})"
            )
        if self.dataset is not None and manifest.get("dataset") not in (None, self.dataset):
            raise ValueError(
                f"{self.manifest_path}: cache is for dataset {manifest.get('dataset')!r}, not {self.dataset!r}"
            )
        return manifest

    def products(self) -> set[str]:
        """Products recorded in the manifest."""
        return set(self.manifest().get("products", {}))

    def record(
        self,
        product: str,
        provider: str,
        parameters: dict[str, Any],
        count: int,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Record (atomically) which provider made ``product`` and how many entries it holds.

        ``extra`` adds fields to the product's entry (e.g. provider ``version``, ``complete``).
        """
        manifest = self.manifest()
        manifest["products"][product] = {
            **(extra or {}),
            "provider": provider,
            "parameters": parameters,
            "count": int(count),
        }
        atomic_write_bytes(
            self.manifest_path, json.dumps(manifest, indent=2, sort_keys=True).encode()
        )

    # ------------------------------------------------------------------ writers
    def write_depth(self, rel: str, depth_m: np.ndarray) -> None:
        """Store a ``(h, w)`` metric depth map (metres, 0 or non-finite = none) as float16."""
        if depth_m.ndim != 2:
            raise ValueError(f"depth for {rel!r}: expected (h, w), got shape {depth_m.shape}")
        clean = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float16)
        self._write_npy(self.path("depth", rel), clean)

    def write_semantics(self, rel: str, labels: np.ndarray) -> None:
        """Store a ``(h, w)`` uint8 map of trained ids (255 = unknown) as a lossless PNG."""
        if labels.ndim != 2 or labels.dtype != np.uint8:
            raise ValueError(
                f"semantics for {rel!r}: expected uint8 (h, w), got {labels.dtype} {labels.shape}"
            )
        ok, encoded = cv2.imencode(".png", labels)
        if not ok:
            raise RuntimeError(f"semantics for {rel!r}: PNG encoding failed")
        atomic_write_bytes(self.path("semantics", rel), encoded.tobytes())

    def write_vfm(self, rel: str, features: np.ndarray) -> None:
        """Store ``(h, w, d)`` VFM features as float16."""
        if features.ndim != 3:
            raise ValueError(f"vfm for {rel!r}: expected (h, w, d), got shape {features.shape}")
        self._write_npy(self.path("vfm", rel), features.astype(np.float16))

    def _write_npy(self, path: Path, array: np.ndarray) -> None:
        buffer = io.BytesIO()
        np.save(buffer, array, allow_pickle=False)
        atomic_write_bytes(path, buffer.getvalue())

    # ------------------------------------------------------------------ readers
    def read_depth(self, rel: str) -> np.ndarray:
        """``(h, w)`` float32 metric depth in metres (0 = none)."""
        return self._read_npy("depth", rel).astype(np.float32)

    def read_semantics(self, rel: str) -> np.ndarray:
        """``(h, w)`` uint8 trained ids, 255 = unknown."""
        path = self._existing("semantics", rel)
        labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if labels is None or labels.ndim != 2:
            raise ValueError(f"{path}: not a single-channel PNG label map")
        return labels

    def read_vfm(self, rel: str) -> np.ndarray:
        """``(h, w, d)`` float32 VFM features."""
        return self._read_npy("vfm", rel).astype(np.float32)

    def _existing(self, product: str, rel: str) -> Path:
        path = self.path(product, rel)
        if not path.is_file():
            raise PseudoLabelMissingError(
                f"pseudo-label {product} for image {rel!r} is missing: expected {path} "
                f"(run `queryocc-prep {product}` for this dataset)"
            )
        return path

    def _read_npy(self, product: str, rel: str) -> np.ndarray:
        path = self._existing(product, rel)
        try:
            return np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise ValueError(f"{path}: corrupt {product} entry ({err})") from err
