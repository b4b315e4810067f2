"""Datamodules that generate their simtown world when it is missing (the demo configs use them).

``configs/demo.yaml`` uses :class:`SimtownDataModule` and ``configs/demo-mixed.yaml``
:class:`SimtownMixedDataModule`, so that a fresh clone needs no prior step:
``queryocc-cli fit --config configs/demo.yaml`` generates the demo's world at ``dataroot`` in
``prepare_data`` (Lightning runs it once per node, before ``setup`` on any rank), exactly the world
``make demo`` and ``queryocc-sim --out data/simtown`` make, and skips that when it is there.
The generator depends on the data stage, never the reverse: ``queryocc_pl`` does not import
``simtown``.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
from pathlib import Path
from typing import Any, Final

from queryocc_pl.atomic_io import atomic_write_bytes
from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from simtown.exports import SimtownSpec, SimtownWorld, ensure_simtown, ensure_simtown_nuscenes

log = logging.getLogger(__name__)

#: The stand-in VFM: timm's DINOv3 ViT-B architecture shrunk, random weights from this seed
#: (real DINOv3 weights cannot be downloaded here; ``queryocc-prep vfm --weights`` takes them).
VFM_MODEL: Final[str] = "vit_base_patch16_dinov3"
VFM_MODEL_KWARGS: Final[dict[str, int]] = {"embed_dim": 64, "depth": 2, "num_heads": 4}
VFM_SEED: Final[int] = 0
VFM_WEIGHTS_FILE: Final[str] = "dinov3-tiny-random.pth"
#: PCA dimensions of the caches (= configs/model/tiny-vfm.yaml's decoder.vfm_dim)
VFM_DIM: Final[int] = 16
VFM_PCA_SAMPLES: Final[int] = 64
VFM_PATCHES_PER_IMAGE: Final[int] = 256
VFM_PATCH_PX: Final[int] = 16


class SimtownDataModule(NuScenesDataModule):
    """:class:`NuScenesDataModule` over a simtown world generated at ``dataroot`` when missing.

    Args:
        dataroot: where the world is (or is written); a world of other parameters there is an
            error, never overwritten.
        prepare_simtown: the world to generate; ``None`` = use ``dataroot`` as it is.
        version: the tables' version folder (simtown writes ``v1.0-simtown``).
        **kwargs: every other :class:`NuScenesDataModule` argument.
    """

    def __init__(
        self,
        dataroot: str,
        prepare_simtown: SimtownWorld | None = None,
        version: str = "v1.0-simtown",
        **kwargs: Any,
    ) -> None:
        super().__init__(dataroot=dataroot, version=version, **kwargs)
        self.prepare_simtown = prepare_simtown

    def prepare_data(self) -> None:
        super().prepare_data()
        if self.prepare_simtown is not None:
            ensure_simtown_nuscenes(
                self.dataroot, self.prepare_simtown.config(), self.prepare_simtown.workers
            )


class SimtownMixedDataModule(MixedDataModule):
    """:class:`MixedDataModule` whose simtown formats are generated in ``prepare_data`` when
    missing, before the children's own ``prepare_data``, and the VFM caches of its AV2 and nuPlan
    children that use them (:func:`ensure_vfm_caches`, a stand-in random DINOv3-architecture ViT).

    Args:
        prepare_simtown: the formats to generate (under ``prepare_simtown.root``; point the
            children's roots there); ``None`` = use the children's folders as they are.
        **kwargs: every :class:`MixedDataModule` argument.
    """

    def __init__(self, prepare_simtown: SimtownSpec | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.prepare_simtown = prepare_simtown

    def prepare_data(self) -> None:
        if self.prepare_simtown is not None:
            ensure_simtown(self.prepare_simtown)
            ensure_vfm_caches(self.datasets, self.prepare_simtown)
        super().prepare_data()


def vfm_weights(root: Path) -> Path:
    """The stand-in ViT's weights at ``root/dinov3-tiny-random.pth``, written once (seeded, the
    global RNG left as it was, so a resumed run draws what an uninterrupted one drew)."""
    path = root / VFM_WEIGHTS_FILE
    if path.is_file():
        return path
    import timm
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(VFM_SEED)
        model = timm.create_model(VFM_MODEL, pretrained=False, num_classes=0, **VFM_MODEL_KWARGS)
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def ensure_vfm_caches(datasets: list[Any], spec: SimtownSpec) -> None:
    """Make the VFM caches of the AV2 and nuPlan children with ``supervision.use_vfm`` by
    ``queryocc-prep vfm`` (in-process), in the cache each child reads by default; a finished
    cache is reused (prep skips what exists), a partial one completed.

    Raises:
        ValueError: ``queryocc-prep`` refused (its one-line message).
    """
    import torch

    from queryocc_pl.cli import prep  # the CLI: heavy, and only needed here

    # the ViT input: the world's camera size in whole patches (AV2's 4:3 cameras at its area)
    width_px, height_px = (int(v) for v in spec.image_size)
    input_hw = [str(max(1, round(v / VFM_PATCH_PX)) * VFM_PATCH_PX) for v in (height_px, width_px)]
    for dm in datasets:
        if not isinstance(dm, (AV2DataModule, NuPlanDataModule)) or not dm.supervision.use_vfm:
            continue
        kind = "av2" if isinstance(dm, AV2DataModule) else "nuplan"
        root = Path(dm.root)
        out = Path(dm.pseudolabel_root) if dm.pseudolabel_root else root / "pseudolabels"
        argv = ["vfm", "--dataset-kind", kind, "--dataroot", str(root), "--out", str(out)]
        argv += [
            "--keyframe-hz",
            str(dm.keyframe_hz),
            "--weights",
            str(vfm_weights(Path(spec.root))),
        ]
        argv += ["--model", VFM_MODEL, "--model-kwargs", json.dumps(VFM_MODEL_KWARGS)]
        argv += ["--dim", str(VFM_DIM), "--pca-samples", str(VFM_PCA_SAMPLES)]
        argv += ["--patches-per-image", str(VFM_PATCHES_PER_IMAGE), "--input-size", *input_hw]
        argv += ["--device", "cpu", "--no-progress"]
        if kind == "nuplan":
            argv += ["--sensor-dir", dm.sensor_dir]
        stdout, stderr = io.StringIO(), io.StringIO()
        # the ViT's construction draws from torch's global RNG: left as it was, so training
        # after this draws the same whether the caches were made now or earlier
        with (
            torch.random.fork_rng(devices=[]),
            contextlib.redirect_stdout(stdout),
            contextlib.redirect_stderr(stderr),
        ):
            status = prep.main(argv)
        if status != 0:
            raise ValueError(f"simtown: {dm.dataset_name} VFM cache: {stderr.getvalue().strip()}")
        summary = json.loads(stdout.getvalue())
        log.info(
            "simtown: %s VFM cache %s: %d made, %d there",
            dm.dataset_name,
            out,
            summary["processed"],
            summary["skipped"],
        )
