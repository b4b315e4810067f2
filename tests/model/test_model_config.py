"""Config dataclasses and the configs/model YAML files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from jsonargparse import ArgumentParser

from queryocc_pl.errors import ConfigError
from queryocc_pl.model.config import LCSConfig, NetworkConfig, load_network_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "model"


def test_defaults_are_the_paper_values() -> None:
    config = NetworkConfig()
    assert config.hidden_dim == 160
    assert config.encoder.backbone == "convnext_base.dinov3_lvd1689m"
    assert config.encoder.pretrained is False
    assert (config.lcs.alpha, config.lcs.d_near_m, config.lcs.d_far_m) == (0.3, 40.0, 100.0)
    assert (config.lcs.infinity_m, config.lcs.k_hr_m, config.lcs.beta) == (180.0, 40.0, 0.8)
    assert (config.lcs.grid_size, config.lcs.fourier_bands) == (625, 16)
    assert (config.bev.n_resblocks, config.bev.n_deformable_layers) == (10, 4)


@pytest.mark.parametrize(
    ("name", "backbone", "hidden", "grid", "vfm"),
    [
        ("queryocc", "convnext_base.dinov3_lvd1689m", 160, 625, 0),
        ("queryocc_r50", "resnet50.a1_in1k", 160, 625, 0),
        ("queryocc_plus", "convnext_base.dinov3_lvd1689m", 160, 625, 16),
        ("tiny", "regnetx_002", 32, 96, 0),
        ("lss", "regnetx_002", 32, 96, 0),
    ],
)
def test_config_files_load(name: str, backbone: str, hidden: int, grid: int, vfm: int) -> None:
    config = load_network_config(CONFIGS / f"{name}.yaml")
    assert config.encoder.backbone == backbone
    # the paper's recipes train pretrained backbones at encoder lr 1e-6; the CPU ones from scratch
    assert config.encoder.pretrained is name.startswith("queryocc")
    assert (config.hidden_dim, config.lcs.grid_size, config.decoder.vfm_dim) == (hidden, grid, vfm)
    assert isinstance(config.lcs.z_range_m, tuple)


def test_lss_config_switches_every_lcs_component_off() -> None:
    config = load_network_config(CONFIGS / "lss.yaml")
    assert config.lcs.depth_bins == "uniform"
    assert config.lcs.contraction is False
    assert config.lcs.point_encoding is False
    assert config.lcs.range_m == 40.0


def test_lightning_cli_style_parse_accepts_the_same_block() -> None:
    # LightningCLI parses `init_args.network` with jsonargparse from the NetworkConfig type hint.
    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--network", type=NetworkConfig)
    cfg = parser.parse_args(
        [
            "--network.hidden_dim=48",
            "--network.lcs.contraction=false",
            "--network.encoder.pretrained=fb_in1k",
        ]
    )
    instantiate = getattr(parser, "instantiate", None) or parser.instantiate_classes
    network = instantiate(cfg).network
    assert network.hidden_dim == 48
    assert network.lcs.contraction is False
    assert network.encoder.pretrained == "fb_in1k"


def test_bad_files_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"missing\.yaml"):
        load_network_config(tmp_path / "missing.yaml")
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("class_path: x\ninit_args:\n  network:\n    lcs: {grdi_size: 3}\n")
    with pytest.raises(ValueError, match=r"unknown.yaml.*grdi_size"):
        load_network_config(unknown)
    flat = tmp_path / "flat.yaml"
    flat.write_text("network:\n  hidden_dim: 3\n")
    with pytest.raises(ValueError, match="init_args: network"):
        load_network_config(flat)
    wrong_type = tmp_path / "wrong.yaml"
    wrong_type.write_text("init_args:\n  network:\n    lcs: {depth_bins: cubic}\n")
    with pytest.raises(ValueError, match="depth_bins"):
        load_network_config(wrong_type)


def test_lss_config_drops_features_beyond_its_grid() -> None:
    # the original LSS and the paper's short-range rows: nothing beyond ±40 m is splatted
    assert load_network_config(CONFIGS / "lss.yaml").lcs.out_of_range == "drop"
    assert load_network_config(CONFIGS / "tiny.yaml").lcs.out_of_range == "clamp"


@pytest.mark.usefixtures("hand_checks")
@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        ({"depth_bins": "cubic"}, "network.lcs.depth_bins must be 'log_linear' or 'uniform'"),
        ({"n_depth_bins": 3}, "n_depth_bins must be >= 4 for log_linear bins, got 3"),
        ({"depth_bins": "uniform", "n_depth_bins": 1}, "n_depth_bins must be >= 2 for uniform"),
        ({"d_min_m": 50.0}, "0 < d_min_m < d_near_m < d_far_m < infinity_m, got 50.0"),
        ({"infinity_m": 90.0}, "0 < d_min_m < d_near_m < d_far_m < infinity_m"),
        ({"alpha": 1.5}, r"network.lcs.alpha must lie in \[0, 1\], got 1.5"),
        ({"depth_bins": "uniform", "d_max_m": 0.5}, "0 < d_min_m < d_max_m for uniform bins"),
    ],
    ids=["layout", "log-linear-count", "uniform-count", "order", "infinity", "alpha", "uniform"],
)
def test_depth_bins_are_checked_when_the_config_is_built(
    overrides: dict[str, object], expected: str
) -> None:
    """Every depth-bin parameter is refused at construction, before any network is built."""
    with pytest.raises(ConfigError, match=expected):
        LCSConfig(**overrides)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=expected):
        NetworkConfig(lcs=replace(LCSConfig(), **overrides))  # type: ignore[arg-type]


def test_the_uniform_layout_ignores_the_log_linear_parameters() -> None:
    lcs = LCSConfig(depth_bins="uniform", n_depth_bins=5, d_near_m=1.0, d_max_m=41.0)
    assert lcs.d_max_m == 41.0
