"""Every shipped training config parses (jsonargparse validates every key and type)."""

from __future__ import annotations

from pathlib import Path

import pytest

from queryocc_pl.cli.main import cli_main

CONFIGS = sorted((Path(__file__).parents[2] / "configs").glob("*.yaml"))


def test_configs_exist() -> None:
    assert {p.name for p in CONFIGS} >= {"demo.yaml", "queryocc.yaml", "queryocc_plus.yaml"}


@pytest.mark.parametrize("config", CONFIGS, ids=lambda p: p.name)
def test_config_parses(config: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["fit", "--config", str(config), "--print_config"])
    assert exit_info.value.code in (0, None)
    printed = capsys.readouterr().out
    assert "class_path: queryocc_pl.model.lightning_module.QueryOccModule" in printed
    assert "n_queries:" in printed
