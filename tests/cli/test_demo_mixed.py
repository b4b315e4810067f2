"""``queryocc-cli fit --config configs/demo-mixed.yaml --trainer.fast_dev_run=true`` on a fresh root.

The config's ``data`` block is run as written except for sizes and paths: a tmp data root that
does not exist yet (so ``prepare_data`` must generate all three formats), 2 scenes x 2 keyframes
at 160x90, one lidar sweep per keyframe (hence ``keyframe_hz`` 10 / 20, see the exporters), and
small query counts. ``prepare_data`` also makes the AV2 and nuPlan VFM caches
(``queryocc-prep vfm`` with a tiny random DINOv3-architecture ViT).

``slow`` (three worlds generated, ~30 s of 2 cores): ``make test`` covers the parts, each
format's datamodule (``tests/data/test_*_datamodule.py``, the simtown exporters in
``tests/simtown``), the mixing (``tests/data/test_mixed_datamodule.py``) and a mixed fit that
resumes (``tests/ops/test_resume.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from queryocc_pl.cli.main import cli_main
from queryocc_pl.pseudolabels import PseudoLabelCache

CONFIG = Path(__file__).parents[2] / "configs" / "demo-mixed.yaml"


@pytest.mark.slow
def test_fast_dev_run_generates_the_data_and_mixes_datasets_in_a_batch(
    tmp_path: Path, mixed_data_yaml: Callable[[Path], Path]
) -> None:
    root = tmp_path / "simtown-mixed"
    data_yaml = mixed_data_yaml(root)
    fit = cli_main(
        [
            "fit",
            "--config",
            str(CONFIG),
            "--data",
            str(data_yaml),
            "--trainer.fast_dev_run=true",
            f"--trainer.default_root_dir={tmp_path / 'out'}",
            "--trainer.enable_progress_bar=false",
        ]
    )
    # generated on the fly, in the three layouts
    assert (root / "nuscenes" / "v1.0-simtown" / "sample.json").is_file()
    assert len(list((root / "av2" / "train").iterdir())) == 1
    assert len(list((root / "nuplan" / "splits" / "trainval").glob("*.db"))) == 1
    assert fit.trainer.global_step == 1
    # the one training batch held samples of at least two datasets; the model logged each
    seen = {
        k.removeprefix("train/samples_"): float(v)
        for k, v in fit.trainer.callback_metrics.items()
        if k.startswith("train/samples_")
    }
    assert len(seen) >= 2, seen
    assert sum(seen.values()) == 3.0
    assert set(seen) <= {"simtown-nuscenes", "simtown-av2", "simtown-nuplan"}
    # the batch the trainer drew is reproducible from the datamodule (epoch 0 of the stream)
    batch = next(iter(fit.datamodule.train_dataloader()))
    assert sorted(set(batch.dataset)) == sorted(seen)
    n_cams = {"simtown-nuscenes": 6, "simtown-av2": 7, "simtown-nuplan": 8}
    assert batch.camera_mask.sum(dim=1).tolist() == [n_cams[d] for d in batch.dataset]
    # AV2 and nuPlan are supervised by lidar and VFM features as the paper mixes them: their
    # caches were made by `queryocc-prep vfm` in prepare_data (16 dims = tiny-vfm's vfm_dim),
    # and their samples carry VFM targets; nuScenes gives semantics, no VFM
    for kind in ("av2", "nuplan"):
        cache = PseudoLabelCache(root / kind / "pseudolabels")
        assert cache.manifest()["dataset"] == kind
        assert cache.manifest()["products"]["vfm"]["complete"] is True
    assert (root / "dinov3-tiny-random.pth").is_file()
    assert batch.vfm is not None
    assert batch.vfm_mask is not None
    assert batch.vfm.shape[-1] == 16
    for row, name in enumerate(batch.dataset):
        assert bool(batch.vfm_mask[row].any()) == (name != "simtown-nuscenes"), name
    assert {"simtown-av2", "simtown-nuplan"} & set(batch.dataset)
    assert "val/RayIoU" in fit.trainer.callback_metrics
