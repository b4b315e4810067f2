"""Config and checkpoint mistakes, through the installed ``queryocc-cli`` in a subprocess: each
exits 2 with one message naming the file or key, at most five lines of stderr besides the run's
log records, no traceback; a run states what it runs (the hyper-parameters a checkpoint replaces
are printed; two fits into one folder keep their own configs).

Slow (``make test-all``): a subprocess each. The same messages are asserted in-process, with the
"before the model is built" checks, in tests/cli/test_user_errors.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from shipped_runs import (
    CONFIGS,
    assert_input_error,
    demo_csv_args,
    demo_overrides,
    demo_step_args,
    run_cli,
    tail,
)

pytestmark = pytest.mark.slow

DEMO = CONFIGS / "demo.yaml"


def test_a_yaml_error_in_the_second_config_names_that_file(tmp_path: Path) -> None:
    broken = tmp_path / "overlay.yaml"
    broken.write_text("model:\n  init_args:\n    lr: [1, 2\n")
    result = run_cli(["fit", "--config", str(DEMO), "--config", str(broken)], timeout_s=120)
    assert_input_error(
        result, "queryocc-cli", f"--config {broken}: not valid YAML: line 4, column 1"
    )


def test_an_overlay_alone_names_its_base(tmp_path: Path) -> None:
    overlay = CONFIGS / "ablations" / "backbone-resnet18.yaml"
    result = run_cli(["fit", "--config", str(overlay)], timeout_s=120)
    assert_input_error(result, "queryocc-cli", "is an overlay: give configs/queryocc.yaml first")


def test_a_value_the_parser_refuses_names_the_key(simtown_root: Path, tmp_path: Path) -> None:
    result = run_cli(
        demo_step_args("fit", simtown_root, tmp_path, "--model.init_args.lr=abc"), timeout_s=120
    )
    assert_input_error(
        result, "queryocc-cli fit", "model.init_args.lr: expected float, got value: abc"
    )


def test_the_lidar_source_with_rendering_rays_names_the_files(
    simtown_root: Path, tmp_path: Path
) -> None:
    """Before: ``render_rays=256: must be >= 0`` at the first batch, no file named."""
    overlay = CONFIGS / "ablations" / "pcd-source-lidar.yaml"
    args = demo_step_args("fit", simtown_root, tmp_path)
    result = run_cli([*args[:3], "--config", str(overlay), *args[3:]], timeout_s=120)
    assert_input_error(
        result,
        "queryocc-cli fit",
        "supervision.source 'lidar' conflicts with supervision.render_rays 256",
        f"data.init_args.supervision.source from {overlay}",
        f"data.init_args.supervision.render_rays from {DEMO}",
    )


def test_an_image_size_the_stride_does_not_divide_names_the_keys(
    simtown_root: Path, tmp_path: Path
) -> None:
    result = run_cli(
        demo_step_args("fit", simtown_root, tmp_path, "--data.init_args.image_size=[90,250]"),
        timeout_s=120,
    )
    assert_input_error(
        result,
        "queryocc-cli fit",
        "data.init_args.image_size [90, 250] (h, w) is not divisible by 16",
    )
    assert not list(tmp_path.rglob("config.yaml"))  # refused before the run started


def test_a_file_that_is_no_checkpoint_is_named(simtown_root: Path, tmp_path: Path) -> None:
    bare = tmp_path / "weights.ckpt"
    torch.save({"network.weight": torch.zeros(2)}, bare)
    args = ["test", *demo_csv_args(simtown_root, tmp_path), "--ckpt_path", str(bare)]
    result = run_cli(args, timeout_s=120)
    assert_input_error(
        result, "queryocc-cli test", f"not a Lightning checkpoint: {bare} (no 'state_dict'"
    )


def test_a_checkpoint_of_another_width_names_the_setting(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    """Before: 118 ``size mismatch for ...`` lines."""
    args = [
        "validate",
        *demo_csv_args(simtown_root, tmp_path),
        "--ckpt_path",
        str(demo_checkpoint),
        "--model.init_args.network.hidden_dim=48",
    ]
    result = run_cli(args, timeout_s=180)
    assert_input_error(
        result,
        "queryocc-cli validate",
        f"checkpoint {demo_checkpoint} does not fit the configured model",
        "network.hidden_dim 32 (checkpoint) vs 48 (config)",
    )
    assert "size mismatch for" not in result.stderr


def test_the_hyper_parameters_a_checkpoint_replaces_are_printed(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path
) -> None:
    overlay = tmp_path / "other-model.yaml"
    overlay.write_text("model:\n  init_args:\n    lr: 0.002\n")
    args = [
        "validate",
        *demo_csv_args(simtown_root, tmp_path),
        "--config",
        str(overlay),
        "--ckpt_path",
        str(demo_checkpoint),
        "--trainer.limit_val_batches=1",
    ]
    result = run_cli(args, timeout_s=300)
    assert result.returncode == 0, tail(result)
    assert "the checkpoint's hyper-parameters replace the config's" in result.stderr, tail(result)
    lines = result.stderr.splitlines()
    assert "  model.init_args.lr: config 0.002 -> checkpoint 0.005" in lines, tail(result)


def test_two_fits_into_one_folder_keep_their_own_config(simtown_root: Path, tmp_path: Path) -> None:
    """The demo's wandb logger (offline), two processes, one ``save_dir``: before, the second
    overwrote the shared ``config.yaml``."""
    out = tmp_path / "out"
    for lr in (0.001, 0.002):
        args = [
            "fit",
            "--config",
            str(DEMO),
            *demo_overrides(simtown_root, out),
            "--trainer.max_steps=1",
            "--trainer.limit_val_batches=0",
            "--trainer.num_sanity_val_steps=0",
            f"--model.init_args.lr={lr}",
        ]
        result = run_cli(args, timeout_s=300)
        assert result.returncode == 0, tail(result)
    assert not (out / "config.yaml").exists()
    runs = sorted((out / "queryocc").glob("*/config.yaml"), key=lambda p: p.stat().st_mtime)
    learning_rates = [yaml.safe_load(p.read_text())["model"]["init_args"]["lr"] for p in runs]
    assert learning_rates == [0.001, 0.002]
