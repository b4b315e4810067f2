"""``queryocc-cli``'s one error path: a config, data or checkpoint error exits 2 with one message
naming the file (and the record or key) and what was expected, without a traceback;
``QUERYOCC_DEBUG=1`` shows the traceback; a bug keeps it.

In-process through ``queryocc_pl.cli.main.main`` (what the console script runs) on the demo
config and the session simtown; the same cases through the installed console script in a
subprocess (exit status, the whole stderr) are tests/cli/test_console_data_errors.py and
test_console_config_errors.py (slow: ``make test-all``).
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from unittest import mock

import pytest
import torch
from shipped_runs import CONFIGS, demo_csv_args, demo_step_args

from queryocc_pl.cli.main import QueryOccCLI, main
from queryocc_pl.cli.user_errors import input_error_message
from queryocc_pl.data.image_transform import ImageReadError
from queryocc_pl.errors import ConfigError

DEMO = CONFIGS / "demo.yaml"
#: at most this many lines of stderr for an input error (the message and the debug hint)
MAX_ERROR_LINES = 5


def _main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """``queryocc-cli ARGS`` in-process: (exit status, stderr)."""
    with mock.patch.object(sys, "argv", ["queryocc-cli", *args]):
        try:
            code = main()
        except SystemExit as exit_info:
            code = exit_info.code if isinstance(exit_info.code, int) else 1
    return code, capsys.readouterr().err


def _assert_input_error(code: int, err: str, *expected: str) -> None:
    """Exit 2, no traceback, and the error line names each of ``expected``."""
    assert code == 2, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    (line,) = [line for line in err.splitlines() if ": error: " in line]
    for text in expected:
        assert text in line, line


class _StopRunError(Exception):
    """Ends a run once the part under test is done."""


# --- config files --------------------------------------------------------------------------------
def test_yaml_error_in_the_second_config_names_that_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "overlay.yaml"
    broken.write_text("model:\n  init_args:\n    lr: [1, 2\n")
    code, err = _main(["fit", "--config", str(DEMO), "--config", str(broken)], capsys)
    _assert_input_error(code, err, f"--config {broken}: not valid YAML: line 4, column 1")
    assert len(err.strip().splitlines()) <= MAX_ERROR_LINES, err  # no usage text either


def test_debug_env_shows_the_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("trainer: [\n")
    monkeypatch.setenv("QUERYOCC_DEBUG", "1")
    with (
        mock.patch.object(sys, "argv", ["queryocc-cli", "fit", "--config", str(broken)]),
        pytest.raises(ConfigError, match="not valid YAML"),
    ):
        main()


def test_overlay_alone_says_which_base_config_to_give_first(
    capsys: pytest.CaptureFixture[str],
) -> None:
    overlay = CONFIGS / "ablations" / "backbone-resnet18.yaml"
    code, err = _main(["fit", "--config", str(overlay)], capsys)
    _assert_input_error(
        code,
        err,
        f"--config {overlay} is an overlay: give configs/queryocc.yaml first",
        f"--config configs/queryocc.yaml --config {overlay}",
    )


# --- config values, checked before the model is built -------------------------------------------
@pytest.mark.parametrize(
    ("override", "expected"),
    [
        (
            "--data.init_args.image_size=[90,250]",
            "data.init_args.image_size [90, 250] (h, w) is not divisible by 16",
        ),
        (
            "--data.init_args.supervision.depth_stride=16",
            "data.init_args.supervision.depth_stride 16 differs from "
            "model.init_args.network.encoder.feature_stride 8",
        ),
    ],
    ids=["image-size", "depth-stride"],
)
def test_stride_mismatch_is_refused_before_the_model_is_built(
    simtown_root: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    override: str,
    expected: str,
) -> None:
    with mock.patch.object(QueryOccCLI, "instantiate_classes", side_effect=_StopRunError) as built:
        code, err = _main(demo_step_args("fit", simtown_root, tmp_path, override), capsys)
    _assert_input_error(code, err, expected)
    assert not built.called


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("--model.init_args.lr=abc", "model.init_args.lr: expected float, got value: abc"),
        (
            "--model.init_args.network.hidden_dim=wide",
            "model.init_args.network.hidden_dim: expected int, got value: wide",
        ),
        ("--trainer.max_stepz=3", "unrecognized arguments: --trainer.max_stepz=3"),
    ],
    ids=["model-value", "nested-dataclass-value", "unknown-key"],
)
def test_a_value_the_parser_refuses_is_one_line_naming_the_key(
    simtown_root: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    override: str,
    expected: str,
) -> None:
    """Not jsonargparse's usage (60 lines) and tree of union subtypes."""
    code, err = _main(demo_step_args("fit", simtown_root, tmp_path, override), capsys)
    _assert_input_error(code, err, expected)
    assert "Union subtypes" not in err, err
    assert "usage:" not in err, err
    assert len(err.strip().splitlines()) <= MAX_ERROR_LINES, err


def test_the_parser_error_in_full_with_the_debug_env(
    simtown_root: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("QUERYOCC_DEBUG", "1")
    code, err = _main(
        demo_step_args("fit", simtown_root, tmp_path, "--model.init_args.lr=abc"), capsys
    )
    assert code == 2
    assert "Union subtypes" in err, err  # jsonargparse's own message, with the usage
    assert "usage:" in err, err


def test_lidar_source_with_render_rays_names_both_settings(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    overlay = CONFIGS / "ablations" / "pcd-source-lidar.yaml"
    args = demo_step_args("fit", simtown_root, tmp_path)
    code, err = _main([*args[:3], "--config", str(overlay), *args[3:]], capsys)
    _assert_input_error(
        code,
        err,
        "supervision.source 'lidar' conflicts with supervision.render_rays 256",
        "set render_rays: 0",
        f"data.init_args.supervision.source from {overlay}",
        f"data.init_args.supervision.render_rays from {DEMO}",
    )
    assert len(err.strip().splitlines()) <= MAX_ERROR_LINES, err


# --- checkpoints --------------------------------------------------------------------------------
def test_a_file_that_is_no_checkpoint_is_named(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    garbage = tmp_path / "model.ckpt"
    garbage.write_bytes(b"not a checkpoint")
    code, err = _main(
        ["test", *demo_csv_args(simtown_root, tmp_path), "--ckpt_path", str(garbage)], capsys
    )
    _assert_input_error(code, err, f"not a Lightning checkpoint: {garbage}")
    bare = tmp_path / "weights.ckpt"
    torch.save({"network.weight": torch.zeros(2)}, bare)
    code, err = _main(
        ["test", *demo_csv_args(simtown_root, tmp_path), "--ckpt_path", str(bare)], capsys
    )
    _assert_input_error(code, err, f"not a Lightning checkpoint: {bare} (no 'state_dict'")


def test_hyper_parameters_the_checkpoint_replaces_are_printed(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    overlay = tmp_path / "other-model.yaml"
    overlay.write_text("model:\n  init_args:\n    lr: 0.002\n    occ_threshold: 0.6\n")
    args = [
        "validate",
        *demo_csv_args(simtown_root, tmp_path),
        "--config",
        str(overlay),
        "--ckpt_path",
        str(demo_checkpoint),
        "--model.init_args.occ_threshold=0.65",  # the command line wins: not replaced
    ]
    built: dict[str, object] = {}

    def stop(cli: QueryOccCLI) -> None:  # the config the model would be built from
        built.update(cli.config["validate"]["model"]["init_args"])
        raise _StopRunError

    with (
        mock.patch.object(QueryOccCLI, "instantiate_classes", autospec=True, side_effect=stop),
        mock.patch.object(sys, "argv", ["queryocc-cli", *args]),
        pytest.raises(_StopRunError),
    ):
        main()
    err = capsys.readouterr().err
    assert "the checkpoint's hyper-parameters replace the config's" in err
    assert "  model.init_args.lr: config 0.002 -> checkpoint 0.005" in err.splitlines()
    assert "occ_threshold" not in err
    assert (built["lr"], built["occ_threshold"]) == (0.005, 0.65)


def test_checkpoint_of_another_width_names_the_setting_not_every_tensor(
    simtown_root: Path, demo_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [
        "validate",
        *demo_csv_args(simtown_root, tmp_path),
        "--trainer.limit_val_batches=1",
        "--ckpt_path",
        str(demo_checkpoint),
        "--model.init_args.network.hidden_dim=48",
    ]
    code, err = _main(args, capsys)
    _assert_input_error(
        code,
        err,
        f"checkpoint {demo_checkpoint} does not fit the configured model",
        "network.hidden_dim 32 (checkpoint) vs 48 (config)",
        "tensor(s) differ in shape",
    )
    assert "size mismatch for" not in err
    assert len(err.strip().splitlines()) <= MAX_ERROR_LINES + 8, err  # Lightning's info lines


# --- data errors --------------------------------------------------------------------------------
def _corrupt_images(simtown_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the simtown with every camera image replaced by bytes that are no JPEG; (the
    copy, one of the images)."""
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    images = sorted((root / "samples").glob("CAM_*/*.jpg"))
    for image in images:
        image.write_bytes(b"not a jpeg")
    return root, images[0]


def test_corrupt_image_during_fit_exits_2_naming_the_file(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root, _ = _corrupt_images(simtown_root, tmp_path)
    code, err = _main(demo_step_args("fit", root, tmp_path / "out"), capsys)
    _assert_input_error(
        code, err, "image file cannot be decoded (corrupt or not an image): ", str(root)
    )


def test_a_bug_keeps_its_traceback(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with (
        mock.patch.object(QueryOccCLI, "instantiate_classes", side_effect=ValueError("a bug")),
        mock.patch.object(
            sys, "argv", ["queryocc-cli", *demo_step_args("fit", simtown_root, tmp_path)]
        ),
        pytest.raises(ValueError, match="a bug"),
    ):
        main()


def test_error_from_a_dataloader_worker_keeps_its_type_and_message() -> None:
    """torch re-raises a worker's exception with its type and the worker's traceback as the
    message; the message printed is the original one."""
    from torch._utils import ExceptionWrapper

    try:
        raise ImageReadError("image file cannot be decoded (corrupt or not an image): /d/a.jpg")
    except ImageReadError:
        wrapper = ExceptionWrapper(where="in DataLoader worker process 0")
    with pytest.raises(ImageReadError) as info:
        wrapper.reraise()
    assert "Traceback" in str(info.value)
    assert input_error_message(info.value) == (
        "image file cannot be decoded (corrupt or not an image): /d/a.jpg"
    )
