import sys
from unittest import mock

import pytest

from queryocc_pl.cli.main import cli_main, model_override_keys


def test_help_lists_the_four_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with mock.patch.object(sys, "argv", ["queryocc-cli"]), pytest.raises(SystemExit) as exit_info:
        cli_main(["--help"])
    assert exit_info.value.code in (0, None)
    out = capsys.readouterr().out
    for sub in ("fit", "validate", "test", "predict"):
        assert sub in out


def test_unknown_config_key_is_rejected_by_jsonargparse(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli_main(["fit", "--trainer.max_epochz=1"])
    assert "max_epochz" in capsys.readouterr().err


def test_model_override_keys_reads_both_argument_forms() -> None:
    args = [
        "test",
        "--config",
        "c.yaml",
        "--model.init_args.occ_threshold",
        "0.6",
        "--model.eval_chunk_size=5000",
        "--trainer.max_steps=3",
        "--model",  # a whole model config is not a key override
        "m.yaml",
    ]
    assert model_override_keys(args) == ["model.init_args.occ_threshold", "model.eval_chunk_size"]
