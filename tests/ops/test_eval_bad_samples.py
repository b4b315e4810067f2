"""Evaluation never substitutes an unreadable sample (``on_bad_sample: skip``): validation and
test leave it out and list its token, so the metrics equal an evaluation of the readable samples
alone; predict writes no file for it and lists it in ``predict_report.json``. Training still
substitutes (tests/ops/test_bad_input.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from ops_bad_samples import BadSampleDataModule
from ops_synthetic import _make_network_config
from shipped_runs import run_torchrun

from queryocc_pl.callbacks import OccupancyPredictionWriter
from queryocc_pl.data import BadSample, QueryOccSample
from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.supervision.config import SupervisionConfig

HERE = Path(__file__).parent
BAD_ITEM = 1  # of the 4 keyframes of simtown's val scene (the test split)


def _make_datamodule(root: Path, **kw: object) -> NuScenesDataModule:
    dm = NuScenesDataModule(
        dataroot=str(root),
        version="v1.0-simtown",
        image_size=(32, 64),
        supervision=SupervisionConfig(
            source="pseudo", offsets=(0,), points_per_frame=500, n_queries=512
        ),
        num_workers=0,
        pin_memory=False,
        on_bad_sample="skip",
        **kw,  # type: ignore[arg-type]
    )
    return dm


def _make_trainer(root: Path) -> pl.Trainer:
    return pl.Trainer(
        default_root_dir=root,
        accelerator="cpu",
        logger=pl.loggers.CSVLogger(root),
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )


@pytest.fixture
def broken_root(simtown_root: Path, tmp_path: Path) -> tuple[Path, list[str]]:
    """A simtown copy whose test item ``BAD_ITEM`` has a corrupt image; the test tokens."""
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    dm = _make_datamodule(root)
    dm.setup("test")
    test = dm.test_set
    tokens = [test.index.keyframes[i].token for i in test.items]
    camera = test.index.keyframes[test.items[BAD_ITEM]].cameras[3]
    (root / camera.filename).write_bytes(b"not a jpeg")
    return root, tokens


def test_eval_sets_return_a_marker_instead_of_a_substitute(
    broken_root: tuple[Path, list[str]],
) -> None:
    root, tokens = broken_root
    dm = _make_datamodule(root)
    dm.setup("test")
    bad = dm.test_set[BAD_ITEM]
    assert isinstance(bad, BadSample)
    assert bad.token == tokens[BAD_ITEM]
    assert "cannot be decoded" in bad.error
    assert "CAM_BACK" in bad.error
    assert isinstance(dm.test_set[BAD_ITEM + 1], QueryOccSample)
    assert dm.test_set.bad_sample_count() == 1
    dm.setup("predict")
    assert isinstance(dm.predict_set[BAD_ITEM], BadSample)
    dm.setup("fit")  # validation (the same scene) leaves it out too
    assert isinstance(dm.val_set[BAD_ITEM], BadSample)
    assert dm.train_set.config.substitute_bad_samples  # training substitutes
    assert not dm.val_set.config.substitute_bad_samples


def test_test_metrics_equal_an_evaluation_of_the_readable_samples_only(
    broken_root: tuple[Path, list[str]], tmp_path: Path
) -> None:
    root, tokens = broken_root
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=320_000)

    skipping = _make_datamodule(root, eval_batch_size=1)  # the bad item is a batch of its own
    trainer = _make_trainer(tmp_path / "skip")
    trainer.test(module, datamodule=skipping)
    report = json.loads((Path(trainer.log_dir) / "test_metrics.json").read_text())
    assert report["num_samples"] == len(tokens) - 1
    assert report["bad_samples"] == 1
    assert report["bad_tokens"] == [tokens[BAD_ITEM]]
    assert trainer.logged_metrics["test/bad_samples"] == 1.0

    # the reference: the same split without the bad keyframe, evaluated in "raise" mode
    reference = _make_datamodule(root, eval_batch_size=1)
    reference.on_bad_sample = "raise"
    reference.setup("test")
    reference.test_set.items = [i for i in reference.test_set.items if i != BAD_ITEM]
    reference.setup = lambda stage=None: None  # keep the edited split when the trainer sets up
    ref_trainer = _make_trainer(tmp_path / "reference")
    ref_trainer.test(module, datamodule=reference)
    expected = json.loads((Path(ref_trainer.log_dir) / "test_metrics.json").read_text())
    assert expected["num_samples"] == len(tokens) - 1
    assert expected["bad_tokens"] == []
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "IoU_geo"):
        assert report[key] == expected[key], key
    assert report["per_class"] == expected["per_class"]


def test_predict_writes_the_readable_samples_and_lists_the_bad_one(
    broken_root: tuple[Path, list[str]], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root, tokens = broken_root
    out = tmp_path / "preds"
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=320_000)
    trainer = _make_trainer(tmp_path / "predict")
    trainer.callbacks.append(OccupancyPredictionWriter(output_dir=str(out)))
    # batches of 2: the bad item shares its batch with a readable one
    trainer.predict(module, datamodule=_make_datamodule(root, eval_batch_size=2))
    report = json.loads((out / "predict_report.json").read_text())
    assert report == {
        "num_samples": len(tokens) - 1,
        "bad_samples": 1,
        "bad_tokens": [tokens[BAD_ITEM]],
        "tokens": sorted(t for i, t in enumerate(tokens) if i != BAD_ITEM),
    }
    written = sorted(p.stem for p in out.glob("*.npz"))
    assert written == sorted(t for i, t in enumerate(tokens) if i != BAD_ITEM)
    assert "predict: 1 unreadable sample(s) have no prediction" in caplog.text


def test_a_test_set_of_only_unreadable_samples_reports_the_counts(tmp_path: Path) -> None:
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=320_000)
    trainer = _make_trainer(tmp_path)
    trainer.test(module, datamodule=BadSampleDataModule(ids=[200, 201], bad=[200, 201]))
    report = json.loads((Path(trainer.log_dir) / "test_metrics.json").read_text())
    assert report["num_samples"] == 0
    assert report["bad_samples"] == 2
    assert report["bad_tokens"] == ["token200", "token201"]
    assert "RayIoU" not in report
    assert "per_class" not in report


@pytest.mark.slow
def test_two_ranks_with_uneven_shards_skip_and_list_the_bad_sample(tmp_path: Path) -> None:
    """3 samples over 2 ranks, the one of rank 1 unreadable: no deadlock (the predict folder is
    resolved once per rank), the report counts and lists over ranks, and the metrics equal a
    single-process evaluation of the 2 readable samples."""
    module = QueryOccModule(network=_make_network_config(), eval_chunk_size=320_000)
    weights = tmp_path / "weights.pt"
    torch.save(module.state_dict(), weights)
    out = tmp_path / "ddp"
    result = run_torchrun([str(HERE / "ddp_bad_samples_worker.py"), str(weights), str(out)])
    assert result.returncode == 0, result.stderr[-4000:]
    (report_path,) = out.rglob("test_metrics.json")
    report = json.loads(report_path.read_text())
    assert (report["num_samples"], report["bad_samples"]) == (2, 1)
    assert report["bad_tokens"] == ["token201"]
    predict = json.loads((out / "preds" / "predict_report.json").read_text())
    assert predict == {
        "num_samples": 2,
        "bad_samples": 1,
        "bad_tokens": ["token201"],
        "tokens": ["token200", "token202"],
    }
    assert sorted(p.name for p in (out / "preds").glob("*.npz")) == [
        "token200.npz",
        "token202.npz",
    ]

    single = _make_trainer(tmp_path / "single")
    single.test(module, datamodule=BadSampleDataModule(ids=[200, 202], bad=[]))
    expected = json.loads((Path(single.log_dir) / "test_metrics.json").read_text())
    assert expected["num_samples"] == 2
    for key in ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "IoU_geo"):
        assert report[key] == expected[key], key
    assert report["per_class"] == expected["per_class"]
