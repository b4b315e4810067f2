"""The shipped configs through the installed ``queryocc-cli``, as a user runs them: exit status 0
on success (``fit && test`` and SLURM see success), non-zero on failure, and 2-process DDP (gloo
on CPU) of ``demo.yaml`` and ``demo-mixed.yaml`` with the configs' own callbacks, every run under a
timeout so that a collective joined by one rank only fails the test instead of hanging CI. The
runs that train (minutes on 2 cores) are ``slow`` (``make test-all``); the refusals before any
model is built are in ``make test``."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest
from shipped_runs import CONFIGS, demo_overrides, run_cli, tail

DDP = ["--trainer.strategy=ddp", "--trainer.devices=2"]


@pytest.mark.slow
def test_demo_fast_dev_run_exits_0_alone_and_under_two_process_ddp(
    simtown_root: Path, tmp_path: Path
) -> None:
    config = ["fit", "--config", str(CONFIGS / "demo.yaml"), "--trainer.fast_dev_run=true"]
    # a fresh clone: no world at the dataroot, the config's prepare_simtown makes it (smaller)
    fresh = tmp_path / "fresh-simtown"
    single = run_cli(
        [
            *config,
            *demo_overrides(simtown_root, tmp_path / "single"),
            f"--data.init_args.dataroot={fresh}",
            "--data.init_args.prepare_simtown.scenes=2",
            "--data.init_args.prepare_simtown.frames=4",
            "--data.init_args.prepare_simtown.val_scenes=1",
            "--data.init_args.prepare_simtown.image_size=[160, 90]",
            "--data.init_args.prepare_simtown.workers=1",
        ]
    )
    assert single.returncode == 0, tail(single)
    assert "Traceback" not in single.stderr
    assert (fresh / "v1.0-simtown" / "sample.json").is_file()
    # fast_dev_run replaces the loggers: pictures go to PNGs, whose folder is a broadcast
    start = time.perf_counter()
    ddp = run_cli([*config, *demo_overrides(simtown_root, tmp_path / "ddp"), *DDP])
    assert ddp.returncode == 0, tail(ddp)
    assert time.perf_counter() - start < 600
    assert "max_steps=1` reached" in ddp.stderr + ddp.stdout


@pytest.mark.slow
def test_demo_mixed_fast_dev_run_exits_0_alone_and_under_two_process_ddp(
    tmp_path: Path, mixed_data_yaml: Callable[[Path], Path]
) -> None:
    data_yaml = mixed_data_yaml(tmp_path / "simtown-mixed")
    config = [
        "fit",
        "--config",
        str(CONFIGS / "demo-mixed.yaml"),
        "--data",
        str(data_yaml),
        "--trainer.fast_dev_run=true",
        "--trainer.enable_progress_bar=false",
    ]
    single = run_cli([*config, f"--trainer.default_root_dir={tmp_path / 'single'}"])
    assert single.returncode == 0, tail(single)  # generated the three formats
    ddp = run_cli([*config, f"--trainer.default_root_dir={tmp_path / 'ddp'}", *DDP])
    assert ddp.returncode == 0, tail(ddp)


@pytest.mark.slow
def test_ddp_with_a_csv_logger_and_pictures_at_every_step(
    simtown_root: Path, tmp_path: Path
) -> None:
    """No image logger: both training and validation pictures are PNGs written by rank 0."""
    out = tmp_path / "csv"
    result = run_cli(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            *demo_overrides(simtown_root, out),
            "--trainer.logger=lightning.pytorch.loggers.CSVLogger",
            f"--trainer.logger.init_args.save_dir={out}",
            "--trainer.max_steps=3",
            "--trainer.val_check_interval=2",
            "--trainer.limit_val_batches=2",
            "--trainer.callbacks+=queryocc_pl.callbacks.OccupancyPictures",
            "--trainer.callbacks.every_n_steps=1",
            *DDP,
        ]
    )
    assert result.returncode == 0, tail(result)
    pictures = sorted(p.name for p in out.rglob("pictures/*.png"))
    train = [p for p in pictures if p.startswith("pictures_train_step")]
    val = [p for p in pictures if p.startswith("pictures_val_step")]
    assert len(train) >= 3, pictures  # steps 1, 2, 3 (the config's own callback draws too)
    assert val, pictures
    # one run folder: both ranks agreed on the CSV logger's version
    (metrics,) = out.rglob("metrics.csv")
    assert metrics.parent.name == "version_0"


@pytest.mark.slow
def test_a_bad_config_key_and_a_missing_dataroot_exit_non_zero(tmp_path: Path) -> None:
    typo = run_cli(["fit", "--config", str(CONFIGS / "demo.yaml"), "--trainer.max_stepz=3"])
    assert typo.returncode == 2, tail(typo)
    assert "max_stepz" in typo.stderr
    missing = run_cli(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            *demo_overrides(tmp_path / "nowhere", tmp_path / "out"),
            "--trainer.fast_dev_run=true",
        ]
    )
    assert missing.returncode != 0, tail(missing)
    assert "nowhere" in missing.stderr


def test_paper_config_without_weights_stops_with_the_weights_message(tmp_path: Path) -> None:
    """An empty hub cache, offline: one message naming the timm model, the files expected and
    both ways to provide them; exit 2 before any model is built or data read."""
    start = time.perf_counter()
    result = run_cli(
        ["fit", "--config", str(CONFIGS / "queryocc.yaml")],
        timeout_s=120,
        env={"HF_HOME": str(tmp_path / "hf"), "HF_HUB_CACHE": str(tmp_path / "hf" / "hub")},
        cwd=tmp_path,
    )
    assert time.perf_counter() - start < 120
    assert result.returncode == 2, tail(result)
    err = result.stderr
    assert "Traceback" not in err, err
    assert "Union" not in err, err
    assert "convnext_base.dinov3_lvd1689m" in err
    assert "timm/convnext_base.dinov3_lvd1689m" in err
    assert "model.safetensors" in err
    assert "pretrained_file" in err
    assert "hub cache" in err
    assert "HF_HUB_OFFLINE=1" in err
    assert not (tmp_path / "outputs").exists()  # stopped before the trainer made its folders


@pytest.mark.slow
def test_random_init_at_the_paper_encoder_lr_needs_an_opt_in(tmp_path: Path) -> None:
    base = [
        "fit",
        "--config",
        str(CONFIGS / "queryocc.yaml"),
        "--model.init_args.network.encoder.pretrained=false",
    ]
    refused = run_cli(base, timeout_s=120, cwd=tmp_path)
    assert refused.returncode == 2, tail(refused)
    assert "random init at encoder_lr 1e-06" in refused.stderr
    assert "allow_random_init" in refused.stderr
