"""The ablation overlays of ``configs/ablations/`` (one per ablation row of the paper, listed in
``docs/ablations.md``) apply over ``configs/queryocc.yaml`` and build what they describe.

For every overlay:

* ``--print_config`` of ``queryocc-cli fit --config configs/queryocc.yaml --config <overlay>``
  (in-process, the console script's own ``cli_main``) shows each value the overlay sets, changes
  at least one value of the recipe, and leaves every value the overlay does not set as the recipe
  has it (an overlay that gives ``model: <file>`` replaces the whole model block, so there only
  the keys outside ``model`` are compared);
* the merged ``data`` block is instantiated (``NuScenesDataModule`` reads nothing before
  ``setup``, so the missing ``data/nuscenes`` does not matter) and its ``SupervisionConfig``
  validates itself;
* the merged ``model`` block is instantiated as the full ``QueryOccModule`` under
  :func:`~queryocc_pl.model.pretrained.skip_pretrained_weights` (the architecture as shipped, no
  hub access); overlays that leave the model block as another overlay (or the recipe) has it
  reuse that build, so each distinct network is built once (~20 networks, about 1 s each for
  the ConvNeXt-Base ones on one core), and the data and model agree (depth stride = feature
  stride, VFM targets iff a VFM head, lidar class frequencies iff lidar supervision).

The installed console script itself (``.venv/bin/queryocc-cli``, a subprocess with the offline
environment) runs ``--print_config`` for the first overlay of each table and for the overlay
that gives ``model: ../model/queryocc_r50.yaml`` (a path resolved relative to the overlay), and
its printed config must equal the in-process one. Each such run costs ~7 s, mostly imports (~6
min for all overlays on 2 cores), while the in-process check runs the same ``cli_main`` on every
overlay in ~0.3 s. The whole file takes ~2 min 10 s on 2 shared cores.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import subprocess
import sys
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
import yaml

from queryocc_pl.cli.main import cli_main

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "configs" / "queryocc.yaml"
ABLATIONS = sorted((ROOT / "configs" / "ablations").glob("*.yaml"))
CONSOLE_SCRIPT = Path(sys.executable).parent / "queryocc-cli"
HEADER_FIELDS = ("# row: ", "# paper: ", "# changes: ")


def _table(path: Path) -> str:
    """The table prefix of an overlay's name (``sampling`` of ``sampling-lidar-dyn2.yaml``)."""
    return path.stem.split("-", 1)[0]


#: run through the console script in a subprocess: the first overlay of each table, and those
#: that replace the model block by a file (its path is resolved relative to the overlay)
CONSOLE_RUNS = sorted(
    set({_table(p): p for p in reversed(ABLATIONS)}.values())
    | {p for p in ABLATIONS if p.read_text().count("\nmodel: ")}
)


def _print_config(*configs: Path) -> dict[str, Any]:
    """``queryocc-cli fit --config ... --print_config`` in-process, parsed."""
    args = ["fit"]
    for config in configs:
        args += ["--config", str(config)]
    out = io.StringIO()
    # sys.argv as the console script sees it (LightningCLI warns about pytest's own arguments)
    with (
        mock.patch.object(sys, "argv", ["queryocc-cli"]),
        contextlib.redirect_stdout(out),
        pytest.raises(SystemExit) as exit_info,
    ):
        cli_main([*args, "--print_config"])
    assert exit_info.value.code in (0, None), out.getvalue()[-2000:]
    return yaml.safe_load(out.getvalue())


@functools.cache
def _recipe() -> dict[str, Any]:
    return _print_config(RECIPE)


@functools.cache
def _merged(path: Path) -> dict[str, Any]:
    return _print_config(RECIPE, path)


def _overlay(path: Path) -> dict[str, Any]:
    """The overlay's YAML, a ``model: <file>`` reference read (relative to the overlay)."""
    overlay = yaml.safe_load(path.read_text())
    if isinstance(overlay.get("model"), str):
        overlay["model"] = yaml.safe_load((path.parent / overlay["model"]).read_text())
    return overlay


def _leaves(tree: Any, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    """``{key path: value}`` of every non-mapping value (lists are values)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[tuple[str, ...], Any] = {}
    for key, value in tree.items():
        out.update(_leaves(value, (*prefix, str(key))))
    return out


def _lookup(tree: dict[str, Any], path: tuple[str, ...]) -> Any:
    for key in path:
        assert isinstance(tree, dict), f"{'.'.join(path)}: {key} is below a value"
        assert key in tree, f"{'.'.join(path)} not in the config"
        tree = tree[key]
    return tree


def _instantiate(key: str, block: dict[str, Any]) -> Any:
    """``block`` (a ``class_path``/``init_args`` spec) instantiated as LightningCLI would."""
    from jsonargparse import ArgumentParser
    from lightning.pytorch import LightningDataModule, LightningModule

    from queryocc_pl.model.pretrained import skip_pretrained_weights

    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(LightningModule if key == "model" else LightningDataModule, key)
    namespace = parser.parse_object({key: block})
    # ``instantiate`` replaced ``instantiate_classes`` in jsonargparse 4.49
    instantiate = getattr(parser, "instantiate", None) or parser.instantiate_classes
    with skip_pretrained_weights():
        return instantiate(namespace)[key]


@functools.cache
def _built_model(model_yaml: str) -> tuple[Any, int]:
    """(network config, parameter count) of the model block dumped in ``model_yaml``."""
    from queryocc_pl.model.lightning_module import QueryOccModule

    module = _instantiate("model", yaml.safe_load(model_yaml))
    assert isinstance(module, QueryOccModule)
    return module.network_config, sum(p.numel() for p in module.parameters())


def test_every_ablation_row_has_an_overlay() -> None:
    assert len(ABLATIONS) >= 30, [p.name for p in ABLATIONS]
    assert {_table(p) for p in ABLATIONS} >= {
        "lcs",
        "pcd",
        "sampling",
        "window",
        "backbone",
        "noise",
        "pseudolabels",
    }
    for path in ABLATIONS:
        text = path.read_text()
        head = text.split("\n", 1)[0]
        assert head.startswith("# "), f"{path.name}: no comment header"
        assert "(tab:" in head or "(fig:" in head, f"{path.name}: no paper label in line 1"
        for field in HEADER_FIELDS:
            assert field in text, f"{path.name}: no '{field.strip()}' line in its header"


@pytest.mark.parametrize("path", ABLATIONS, ids=lambda p: p.stem)
def test_overlay_sets_its_values_and_keeps_the_rest(path: Path) -> None:
    merged, recipe, overlay = _merged(path), _recipe(), _overlay(path)
    overlay_leaves = _leaves(overlay)
    for key, value in overlay_leaves.items():
        assert _lookup(merged, key) == value, f"{'.'.join(key)}: {_lookup(merged, key)!r}"
    replaced = (
        {"model"} if isinstance(yaml.safe_load(path.read_text()).get("model"), str) else set()
    )
    recipe_leaves, merged_leaves = _leaves(recipe), _leaves(merged)
    kept = {k for k in recipe_leaves if k not in overlay_leaves and k[0] not in replaced}
    changed = {k: merged_leaves.get(k) for k in kept if merged_leaves.get(k) != recipe_leaves[k]}
    assert not changed, f"values the overlay does not set changed: {changed}"
    differs = [k for k in merged_leaves if merged_leaves[k] != recipe_leaves.get(k)]
    assert differs, f"{path.name} changes nothing of configs/queryocc.yaml"


@pytest.mark.parametrize("path", ABLATIONS, ids=lambda p: p.stem)
def test_overlay_instantiates(path: Path) -> None:
    from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
    from queryocc_pl.supervision.builder import SupervisionConfig

    merged, overlay = _merged(path), _overlay(path)
    datamodule = _instantiate("data", merged["data"])
    assert isinstance(datamodule, NuScenesDataModule)
    supervision = datamodule.supervision
    assert isinstance(supervision, SupervisionConfig)
    for key, value in _leaves(overlay.get("data", {}).get("init_args", {})).items():
        target = supervision if key[0] == "supervision" else datamodule
        got = getattr(target, key[-1])
        assert (list(got) if isinstance(got, tuple) else got) == value, ".".join(key)

    network, n_params = _built_model(yaml.safe_dump(merged["model"], sort_keys=True))
    assert n_params > 1_000_000
    for key, value in _leaves(overlay.get("model", {}).get("init_args", {})).items():
        if key[0] != "network":
            continue
        got = network
        for name in key[1:]:
            got = getattr(got, name)
        assert (list(got) if isinstance(got, tuple) else got) == value, ".".join(key)
    init_args = merged["model"]["init_args"]
    assert supervision.depth_stride == network.encoder.feature_stride
    assert supervision.use_vfm == (network.decoder.vfm_dim > 0)
    expected_weights = "lidar" if supervision.uses_lidar else "pseudo"
    assert init_args["class_weights"] == expected_weights


@pytest.mark.parametrize("path", CONSOLE_RUNS, ids=lambda p: p.stem)
def test_console_script_prints_the_merged_config(path: Path) -> None:
    env = {**os.environ, "WANDB_MODE": "offline", "HF_HUB_OFFLINE": "1"}
    result = subprocess.run(
        [CONSOLE_SCRIPT, "fit", "--config", RECIPE, "--config", path, "--print_config"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    printed = yaml.safe_load(result.stdout)
    for key, value in _leaves(_overlay(path)).items():
        assert _lookup(printed, key) == value, ".".join(key)
    assert printed == _merged(path)


_LCS = "model.init_args.network.lcs."
_SUP = "data.init_args.supervision."
_SHORT = {_LCS + "contraction": False, _LCS + "out_of_range": "drop", _SUP + "max_range_m": 40.0}
_NOISE = {
    "sem5": (0.0, 0.05),
    "sem10": (0.0, 0.1),
    "sem20": (0.0, 0.2),
    "depth1e-3": (1e-3, 0.0),
    "depth5e-3": (5e-3, 0.0),
    "depth1e-2": (1e-2, 0.0),
    "depth1e-3-sem5": (1e-3, 0.05),
    "depth5e-3-sem10": (5e-3, 0.1),
    "depth1e-2-sem20": (1e-2, 0.2),
}
#: the paper's wording for rows the code has to interpret: overlay -> {dotted key: merged value}
EXPECTED: dict[str, dict[str, Any]] = {
    # "Short-range variants (Row 1 & 2) ... far away queries (beyond 40 m range) are excluded"
    "lcs-lss": _SHORT,
    "lcs-loglin": _SHORT,
    # "For long-range without contraction (Row 3), far away queries/features are mapped to the
    # BEV boundary"
    "lcs-loglin-longsup": {
        _LCS + "contraction": False,
        _LCS + "out_of_range": "clamp",
        _SUP + "max_range_m": None,
    },
    # "we implement a rendering-based baseline ... using identical supervision sources"
    "supervision-rendering-only": {
        "model.init_args.supervision_mode": "rendering",
        _SUP + "render_rays": 8192,
        _SUP + "use_vfm": True,
    },
    "supervision-query-rendering": {
        "model.init_args.supervision_mode": "query+rendering",
        _SUP + "render_rays": 8192,
        _SUP + "use_vfm": True,
    },
    "pseudolabels-grounded-sam2": {
        "data.init_args.pseudolabel_root": "data/nuscenes/pseudolabels_grounded_sam2"
    },
    **{
        f"noise-{row}": {
            _SUP + "inverse_depth_noise_std": std,
            _SUP + "label_flip_fraction": flip,
        }
        for row, (std, flip) in _NOISE.items()
    },
}


def test_every_pseudo_label_noise_row_has_an_overlay() -> None:
    names = {p.stem for p in ABLATIONS}
    assert {f"noise-{row}" for row in _NOISE} <= names
    assert set(EXPECTED) <= names


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_overlay_values_follow_the_paper(name: str) -> None:
    merged = _merged(ROOT / "configs" / "ablations" / f"{name}.yaml")
    for key, value in EXPECTED[name].items():
        assert _lookup(merged, tuple(key.split("."))) == value, key
    # the recipe itself: no noise, clamping (it is contracted), no range
    recipe = _recipe()
    assert _lookup(recipe, (*_SUP.split(".")[:-1], "label_flip_fraction")) == 0.0
    assert _lookup(recipe, (*_SUP.split(".")[:-1], "inverse_depth_noise_std")) == 0.0
    assert _lookup(recipe, (*_LCS.split(".")[:-1], "out_of_range")) == "clamp"
