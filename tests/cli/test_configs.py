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


def test_demo_config_generates_the_world_make_demo_trains_on() -> None:
    """configs/demo.yaml's prepare_simtown and `make demo` (simtown/demo.py) make the same world."""
    import yaml

    from simtown.demo import DEMO_SIM
    from simtown.exports import SimtownWorld

    config = yaml.safe_load((Path(__file__).parents[2] / "configs" / "demo.yaml").read_text())
    world = SimtownWorld(**config["data"]["init_args"]["prepare_simtown"])
    assert {k: getattr(world, k) for k in DEMO_SIM} == DEMO_SIM
    assert world.config() == SimtownWorld().config()  # queryocc-sim's defaults: image, lidar
