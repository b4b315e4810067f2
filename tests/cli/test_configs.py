"""Every shipped training config parses (jsonargparse validates every key and type)."""

from __future__ import annotations

from pathlib import Path

import pytest

from queryocc_pl.cli.main import cli_main

#: overlays applied over a full config (``--config BASE --config OVERLAY``) -> their bases
OVERLAYS = {"queryocc_extended.yaml": ("queryocc.yaml", "queryocc_plus.yaml")}
CONFIG_DIR = Path(__file__).parents[2] / "configs"
CONFIGS = sorted(p for p in CONFIG_DIR.glob("*.yaml") if p.name not in OVERLAYS)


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


def _printed_supervision(capsys: pytest.CaptureFixture[str], *configs: str) -> dict:
    import yaml

    argv = ["fit"]
    for name in configs:
        argv += ["--config", str(CONFIG_DIR / name)]
    with pytest.raises(SystemExit) as exit_info:
        cli_main([*argv, "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)["data"]["init_args"]["supervision"]


@pytest.mark.parametrize("base", OVERLAYS["queryocc_extended.yaml"])
def test_paper_configs_leave_out_the_sky_additions_and_the_overlay_adds_them(
    base: str, capsys: pytest.CaptureFixture[str]
) -> None:
    paper = _printed_supervision(capsys, base)
    assert (paper["free_space_rays"], paper["far_depth_targets"]) == (False, False)
    extended = _printed_supervision(capsys, base, "queryocc_extended.yaml")
    assert (extended["free_space_rays"], extended["far_depth_targets"]) == (True, True)
    # the overlay changes nothing else
    assert {k: v for k, v in extended.items() if k not in paper or paper[k] != v} == {
        "free_space_rays": True,
        "far_depth_targets": True,
    }


def test_demo_config_generates_the_world_make_demo_trains_on() -> None:
    """configs/demo.yaml's prepare_simtown and `make demo` (simtown/demo.py) make the same world."""
    import yaml

    from simtown.demo import DEMO_SIM
    from simtown.exports import SimtownWorld

    config = yaml.safe_load((Path(__file__).parents[2] / "configs" / "demo.yaml").read_text())
    world = SimtownWorld(**config["data"]["init_args"]["prepare_simtown"])
    assert {k: getattr(world, k) for k in DEMO_SIM} == DEMO_SIM
    assert world.config() == SimtownWorld().config()  # queryocc-sim's defaults: image, lidar
