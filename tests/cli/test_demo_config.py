"""configs/demo.yaml through queryocc-cli on a tiny generated simtown: fit (an offline wandb run
with the validation pictures), test, predict (into the writer's folder). ``slow`` (three runs
with an offline wandb run, ~35 s of 2 cores): ``make test`` has each part, the demo config's fit,
test and predict in-process with the CSV logger (``tests/ops/test_scoring_runs.py``, the shared
``demo_checkpoint``), its wandb pictures and 3D objects (``tests/callbacks``), and the
checkpoint's round trip (``tests/model/test_lightning_module.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lightning.pytorch.loggers import WandbLogger
from PIL import Image

from queryocc_pl.cli.main import cli_main
from queryocc_pl.evaluation.run_dir import run_report_dir

CONFIG = str(Path(__file__).parents[2] / "configs" / "demo.yaml")


def _overrides(root: Path, out: Path) -> list[str]:
    return [
        f"--data.init_args.dataroot={root}",
        "--data.init_args.prepare_simtown=null",  # the test's own world is there already
        "--data.init_args.num_workers=0",
        "--data.init_args.supervision.n_queries=4096",
        "--data.init_args.supervision.points_per_frame=2000",
        f"--trainer.default_root_dir={out}",
        f"--trainer.logger.init_args.save_dir={out}",
        "--trainer.enable_progress_bar=false",
    ]


@pytest.mark.slow
def test_demo_config_fits_tests_and_predicts(simtown_root: Path, tmp_path: Path) -> None:
    fit = cli_main(
        [
            "fit",
            "--config",
            CONFIG,
            *_overrides(simtown_root, tmp_path),
            "--trainer.max_steps=2",
            "--trainer.val_check_interval=2",
            "--trainer.limit_val_batches=1",
            "--trainer.num_sanity_val_steps=0",
        ]
    )
    assert fit.trainer.global_step == 2
    assert np.isfinite(float(fit.trainer.logged_metrics["train/loss"]))
    assert "val/RayIoU" in fit.trainer.logged_metrics
    (last_callback,) = [c for c in fit.trainer.checkpoint_callbacks if c.save_last]
    last = Path(last_callback.last_model_path)  # LastCheckpoint wrote the final step
    assert last.is_file()
    # the config's logger: an offline wandb run with the OccupancyPictures strip of the validation
    logger = fit.trainer.logger
    assert isinstance(logger, WandbLogger)
    run_dir = Path(logger.experiment.dir).parent
    logger.experiment.finish()
    assert run_dir.name.startswith("offline-run-")
    images = sorted((run_dir / "files" / "media" / "images" / "pictures").glob("val_*.png"))
    assert len(images) == 1
    assert np.asarray(Image.open(images[0])).shape == (200, 4 * 200 + 3 * 4, 3)

    test = cli_main(
        [
            "test",
            "--config",
            CONFIG,
            *_overrides(simtown_root, tmp_path),
            f"--ckpt_path={last}",
            "--trainer.limit_test_batches=1",
            # the checkpoint's hyper-parameters say 0.7: the command line still wins
            "--model.init_args.occ_threshold=0.55",
        ]
    )
    assert test.model.hparams.occ_threshold == 0.55
    report_dir = run_report_dir(test.trainer)
    # the WandbLogger's log_dir is the save_dir all runs share; the report goes to the run's own
    assert report_dir != Path(test.trainer.log_dir)
    assert report_dir.parent.parent == tmp_path
    report = json.loads((report_dir / "test_metrics.json").read_text())
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "mIoU_dynamic", "IoU_geo"):
        assert key in report
    assert report["source"] == {"command": "test", "occ_threshold": 0.55}

    out = tmp_path / "pred"
    cli_main(
        [
            "predict",
            "--config",
            CONFIG,
            *_overrides(simtown_root, tmp_path),
            f"--ckpt_path={last}",
            "--trainer.limit_predict_batches=1",
            f"--trainer.callbacks.output_dir={out}",
        ]
    )
    # the Occ3D submission files of the config's writer (its output_dir from the command line)
    files = sorted(out.glob("*.npz"))
    assert len(files) == 1
    report = json.loads((out / "predict_report.json").read_text())
    assert (report["num_samples"], report["bad_samples"], report["bad_tokens"]) == (1, 0, [])
    pred = np.load(files[0])["pred"]
    assert pred.shape == (200, 200, 16)
    assert pred.dtype == np.uint8
