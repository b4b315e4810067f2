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
  reuse that build, so each distinct network is built once (24 networks), and the data and
  model agree (depth stride = feature stride, VFM targets iff a VFM head, lidar class
  frequencies iff lidar supervision).

Reading a value back proves only that it was parsed, so every setting an overlay changes is
also probed on what was built from it (:data:`PROBES` names the probe of each setting, and a
setting without one fails); each probe runs on the recipe too, the row the overlays differ
from:

* the network, right after its build (:class:`BuiltModel`; tiny tensors, then the network is
  dropped): feature pixels lifted to ego x = 10 m and 60 m through its lift-contract-splat (the
  cell the splat puts each into, or none) and the decoder's grid coordinate of queries there,
  against a reference of eq. 2 / the linear grid and the paper's reading of the LCS rows
  (contracted, dropped, clamped to the border); its depth-bin buffer; whether its point
  features are LSS's ``p_d * eps``; its timm backbone (architecture and tag, blocks per stage,
  channels of a forward); the width of its VFM output; the loss terms a training step takes on a
  batch with queries and rays; its class-weight table;
* the data, through the ``NuScenesDataset`` the built datamodule configures, on a tiny
  nuScenes-format world written once (:func:`_write_world`: 17 keyframes of one camera, a
  pseudo-label cache under each overlay's root, lidar sweeps and images; surfaces at 10 m and
  60 m, every 10th pixel a car), one sample each with fewer queries and points per frame: the
  keyframes and the source the queries come from (by their times), their range, the shares of
  dynamic and of far points, the pseudo-label noise measured on the drawn points and in the
  depth targets, the cache read, the input size, the VFM targets and the rendering rays; the
  points per frame through ``build_supervision`` of one large frame.

The dataset-scaling overlays (``data-*.yaml``) replace the ``data`` block by a
``MixedDataModule``: their nuScenes child must equal the recipe's data block with the lidar-source
row applied (the row their tables add data to), the other children are probed on their built
datamodules and sample options, the mixture on its weights (the documented keyframe counts), and
the network on its VFM head (:func:`test_dataset_rows_mix_their_datasets`); the NuScenes-world
probes above do not apply to them.

The installed console script itself (``.venv/bin/queryocc-cli``, a subprocess with the offline
environment, ~7 s mostly imports) runs ``--print_config`` once, for the overlay that gives
``model: ../model/queryocc_r50.yaml`` (a path resolved relative to the overlay), and its printed
config must equal the in-process one. In-process, the first run's LightningCLI parser is reused
by the later ones (its setup is a third of a run; a run then takes ~0.7 s of CPU), and a timm
backbone is randomly initialised once per architecture in a row and deep-copied into each
network (the initialisation is most of a ConvNeXt-Base build).

``make test`` checks a part of the overlays (:data:`FAST_OVERLAYS`: of the rows of one ablation
that set the same keys, the first by name); the others differ from it only in values and are
marked ``slow``, so ``make test-all`` (CI) checks every overlay.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
import math
import os
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Final
from unittest import mock

import numpy as np
import pytest
import timm
import torch
import yaml

from queryocc_pl.classes import DYNAMIC_TRAIN_IDS, TRAIN_CLASS_NAMES
from queryocc_pl.cli.main import QueryOccCLI, cli_main

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "configs" / "queryocc.yaml"
ABLATION_DIR = ROOT / "configs" / "ablations"
ABLATIONS = sorted(ABLATION_DIR.glob("*.yaml"))
CONSOLE_SCRIPT = Path(sys.executable).parent / "queryocc-cli"
HEADER_FIELDS = ("# row: ", "# paper: ", "# changes: ")
_SLOW: Final = pytest.mark.slow


def _table(path: Path) -> str:
    """The table prefix of an overlay's name (``sampling`` of ``sampling-lidar-dyn2.yaml``)."""
    return path.stem.split("-", 1)[0]


def _gives_model_file(path: Path) -> bool:
    return isinstance(yaml.safe_load(path.read_text()).get("model"), str)


def _replaces_data(path: Path) -> bool:
    """Whether an overlay gives a ``data.class_path`` (a ``MixedDataModule``: the dataset rows)."""
    data = yaml.safe_load(path.read_text()).get("data") or {}
    return "class_path" in data


#: run through the console script in a subprocess: the overlay that replaces the model block by
#: a file (its path is resolved relative to the overlay); every other overlay runs the same
#: ``cli_main`` in-process only
CONSOLE_RUN = next(p for p in ABLATIONS if _gives_model_file(p))


#: what ``LightningCLI.setup_parser`` of the first in-process run set on its CLI (the parser
#: and its 4 subcommand parsers with the Trainer's, model's and data's arguments: a third of a
#: ``--print_config``), reused by the later runs; the console script's own run (a fresh parser)
#: must print what a reused one does
_CLI_PARSER: dict[str, Any] = {}
_SETUP_PARSER: Final = QueryOccCLI.setup_parser


def _setup_parser_once(cli: QueryOccCLI, *args: Any, **kwargs: Any) -> None:
    if not _CLI_PARSER:
        before = dict(vars(cli))
        _SETUP_PARSER(cli, *args, **kwargs)
        _CLI_PARSER.update({k: v for k, v in vars(cli).items() if before.get(k) is not v})
    vars(cli).update(_CLI_PARSER)


def _print_config(*configs: Path) -> dict[str, Any]:
    """``queryocc-cli fit --config ... --print_config`` in-process (the console script's
    ``cli_main``, on the parser of the first run), parsed."""
    args = ["fit"]
    for config in configs:
        args += ["--config", str(config)]
    out = io.StringIO()
    # sys.argv as the console script sees it (LightningCLI warns about pytest's own arguments)
    with (
        mock.patch.object(sys, "argv", ["queryocc-cli"]),
        mock.patch.object(QueryOccCLI, "setup_parser", _setup_parser_once),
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
    return _recipe() if path == RECIPE else _print_config(RECIPE, path)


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


def _given_in(printed: Any, given: Any) -> bool:
    """Whether ``printed`` (a ``--print_config`` value) holds ``given`` (an overlay's value): a
    mapping holds each given key with its value, a list of mappings (the datasets of a mixture,
    printed with every default) holds each given entry in order, anything else is equal."""
    if isinstance(given, dict):
        return isinstance(printed, dict) and all(
            key in printed and _given_in(printed[key], value) for key, value in given.items()
        )
    if isinstance(given, list) and any(isinstance(item, dict) for item in given):
        return (
            isinstance(printed, list)
            and len(printed) == len(given)
            and all(_given_in(p, g) for p, g in zip(printed, given, strict=True))
        )
    return printed == given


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


def _settings(path: Path) -> set[str]:
    """The dotted keys an overlay sets; of a ``model: <file>`` those whose value differs from
    ``configs/model/queryocc.yaml``'s."""
    raw = yaml.safe_load(path.read_text())
    model_file = raw.pop("model") if isinstance(raw.get("model"), str) else None
    keys = {".".join(key) for key in _leaves(raw)}
    if model_file is not None:
        recipe_model = yaml.safe_load(RECIPE.read_text())["model"]
        base = _leaves(yaml.safe_load((RECIPE.parent / recipe_model).read_text()))
        given = _leaves(yaml.safe_load((path.parent / model_file).read_text()))
        keys |= {".".join(("model", *k)) for k, v in given.items() if base.get(k) != v}
    return keys


def _name(path: Path) -> str:
    return "recipe" if path == RECIPE else path.stem


def _fast_overlays() -> frozenset[Path]:
    """The overlays ``make test`` checks: of each table's overlays that set the same keys (the
    rows of one ablation, e.g. the six point budgets), the first by name; the others differ from
    it only in values and are ``slow`` (``make test-all``, CI, checks them all)."""
    rows: dict[tuple[str, frozenset[str]], list[Path]] = {}
    for path in ABLATIONS:
        rows.setdefault((_table(path), frozenset(_settings(path))), []).append(path)
    return frozenset(path for group in rows.values() for path in group[:1])


FAST_OVERLAYS: Final[frozenset[Path]] = _fast_overlays()


def _params(paths: list[Path]) -> list[Any]:
    """``paths`` as parameters, the overlays outside :data:`FAST_OVERLAYS` marked ``slow``."""
    return [
        pytest.param(p, id=_name(p), marks=() if p == RECIPE or p in FAST_OVERLAYS else _SLOW)
        for p in paths
    ]


def _setting(*prefixes: str) -> list[Any]:
    """The recipe and every overlay that sets a key under one of ``prefixes``, as parameters."""
    return _params(
        [RECIPE] + [p for p in ABLATIONS if any(k.startswith(prefixes) for k in _settings(p))]
    )


_LCS = "model.init_args.network.lcs."
_SUP = "data.init_args.supervision."
#: setting (a dotted key prefix) -> the test that probes it on the built objects
PROBES: Final[dict[str, str]] = {
    _LCS: "test_lcs_splats_and_decodes_probe_points_where_its_grid_says",
    _LCS + "depth_bins": "test_lcs_depth_bins_and_point_features",
    _LCS + "d_near_m": "test_lcs_depth_bins_and_point_features",
    _LCS + "point_encoding": "test_lcs_depth_bins_and_point_features",
    "model.init_args.network.encoder.backbone": "test_encoder_is_the_named_timm_backbone",
    "model.init_args.network.decoder.vfm_dim": "test_vfm_rows_decode_and_load_vfm_features",
    _SUP + "use_vfm": "test_vfm_rows_decode_and_load_vfm_features",
    "model.init_args.supervision_mode": "test_supervision_mode_takes_its_losses_and_rays",
    _SUP + "render_rays": "test_supervision_mode_takes_its_losses_and_rays",
    "model.init_args.class_weights": "test_class_weights_follow_the_supervision_source",
    _SUP + "source": "test_supervision_source_gives_the_points",
    _SUP + "strategy": "test_sampling_strategy_reweights_the_points",
    _SUP + "dynamic_factor": "test_sampling_strategy_reweights_the_points",
    _SUP + "max_range_m": "test_queries_stay_within_max_range",
    _SUP + "offsets": "test_window_supervises_its_keyframes",
    _SUP + "inverse_depth_noise_std": "test_noise_perturbs_the_loaded_depth_and_labels",
    _SUP + "label_flip_fraction": "test_noise_perturbs_the_loaded_depth_and_labels",
    _SUP + "points_per_frame": "test_points_per_frame_are_kept",
    "data.init_args.pseudolabel_root": "test_pseudolabel_root_is_the_cache_read",
    "data.init_args.image_size": "test_image_size_is_the_network_input",
    # the dataset rows: a MixedDataModule in place of the recipe's data block
    **dict.fromkeys(
        (
            "data.class_path",
            "data.init_args.datasets",
            "data.init_args.weights",
            "data.init_args.eval_dataset",
            "data.init_args.batch_size",
            "data.init_args.num_workers",
        ),
        "test_dataset_rows_mix_their_datasets",
    ),
}


# ------------------------------------------------------------------ the built network, probed
#: ego x (metres, y = z = 0) of the lift-contract-splat and decoder probes: inside the
#: high-resolution range of every row, and beyond the +-40 m of the linear rows
PROBE_X_M: Final[tuple[float, ...]] = (10.0, 60.0)
#: the rotation of every probe camera: looking along ego +x (camera x, y = ego -y, -z)
EGO_R_CAM: Final[np.ndarray] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: timm architecture -> (blocks per stage, channels of its stride 8 / 16 / 32 stages), as the
#: ResNet and ConvNeXt papers give them
BACKBONES: Final[dict[str, tuple[tuple[int, ...], tuple[int, ...]]]] = {
    "resnet18": ((2, 2, 2, 2), (128, 256, 512)),
    "resnet34": ((3, 4, 6, 3), (128, 256, 512)),
    "resnet50": ((3, 4, 6, 3), (512, 1024, 2048)),
    "resnet101": ((3, 4, 23, 3), (512, 1024, 2048)),
    "convnext_tiny": ((3, 3, 9, 3), (192, 384, 768)),
    "convnext_small": ((3, 3, 27, 3), (192, 384, 768)),
    "convnext_base": ((3, 3, 27, 3), (256, 512, 1024)),
}


@dataclass(frozen=True)
class BuiltModel:
    """A built ``QueryOccModule``: its config and what probes of its modules returned.

    Attributes:
        network: the module's ``network_config`` (read back).
        n_params: its parameter count.
        grid_size: cells per side of the grid the lift-contract-splat splats into.
        landing: per :data:`PROBE_X_M`, the ``(ix, iy)`` cell the splat puts a feature pixel
            lifted to ego ``(x, 0, 0)`` into, or None when it leaves it out.
        query_u: per :data:`PROBE_X_M`, the decoder's unit grid coordinate of a query there.
        depth_bins_m: the lift's depth-bin buffer.
        lss_features: whether the splatted features of a pixel sum over its bins to its
            context feature (LSS's ``p_d * eps``; the point encoding does not).
        backbone: ``architecture.tag`` of the built timm backbone.
        stage_depths: blocks per stage of the backbone.
        stage_channels: stride -> channels of the fused stages in a forward of a 64 x 64 image.
        vfm_width: the width of the decoder's ``vfm`` output (0: none).
        loss_terms: the loss terms present in a training step's loss of a batch with queries
            and rays.
        class_weight: the semantic loss's class-weight buffer.
    """

    network: Any
    n_params: int
    grid_size: int
    landing: dict[float, tuple[int, int] | None]
    query_u: dict[float, float]
    depth_bins_m: torch.Tensor
    lss_features: bool
    backbone: str
    stage_depths: tuple[int, ...]
    stage_channels: dict[int, int]
    vfm_width: int
    loss_terms: frozenset[str]
    class_weight: torch.Tensor


def _probe_lcs(lcs: Any) -> tuple[int, dict[float, tuple[int, int] | None], bool]:
    """(grid size, landing, lss_features) of a built ``LiftContractSplat``.

    One camera per probe point, looking along ego +x from ``x - first bin centre``, sees one
    feature pixel on its optical axis, so that pixel's first bin lifts exactly to ``(x, 0, 0)``.
    The splat is replaced by a recorder of the ranks ``forward`` computed (the dense BEV of a
    1250-cell grid would be ~1 GB).
    """
    from queryocc_pl.geometry.camera_rig import CameraRig
    from queryocc_pl.model import lift_contract_splat

    n, c, d, stride = len(PROBE_X_M), lcs.channels, lcs.depth_bins_m.numel(), lcs.feature_stride
    ego_SE3_cam = torch.eye(4).repeat(1, n, 1, 1)
    ego_SE3_cam[..., :3, :3] = torch.from_numpy(EGO_R_CAM).float()
    ego_SE3_cam[0, :, 0, 3] = torch.tensor(PROBE_X_M) - lcs.depth_bins_m[0]
    intrinsics = torch.tensor([[stride, 0.0, stride / 2], [0.0, stride, stride / 2], [0, 0, 1.0]])
    rig = CameraRig(
        images=torch.zeros(1, n, 3, stride, stride),
        camera_mask=torch.ones(1, n, dtype=torch.bool),
        intrinsics=intrinsics.expand(1, n, 3, 3).clone(),
        ego_SE3_cam=ego_SE3_cam,
        cam_time_s=torch.zeros(1, n),
    )
    features = torch.randn(1, n, c, 1, 1, generator=torch.Generator().manual_seed(0))
    with (
        torch.no_grad(),
        mock.patch.object(
            lift_contract_splat, "splat_to_grid", return_value=torch.zeros(1, c, 1, 1)
        ) as splat,
    ):
        lcs(features, rig)
        context = lcs.depth_net(features.flatten(0, 1))[:, d:, 0, 0]  # (n, c)
    point_features, ranks, grid_size = splat.call_args.args
    landing: dict[float, tuple[int, int] | None] = {}
    for k, x_m in enumerate(PROBE_X_M):
        rank = int(ranks[0, k * d])  # (b, n, h, w, d) order: camera k, its pixel, bin 0
        landing[x_m] = None if rank == grid_size**2 else (rank // grid_size, rank % grid_size)
    per_pixel = point_features.view(n, d, c).sum(dim=1)
    return grid_size, landing, bool(torch.allclose(per_pixel, context, atol=1e-5))


def _probe_encoder(encoder: Any) -> tuple[str, tuple[int, ...], dict[int, int]]:
    """(``architecture.tag``, blocks per stage, stride -> channels) of a built encoder."""
    backbone = encoder.backbone
    cfg = backbone.pretrained_cfg
    depths = tuple(
        len(child) if name.startswith("layer") else len(child.blocks)
        for name, child in backbone.named_children()
        if name.startswith(("layer", "stages_"))
    )
    backbone.eval()  # BatchNorm of a 2 x 2 map: running statistics (the network is dropped)
    with torch.no_grad():
        levels = backbone(torch.zeros(1, 3, 64, 64))
    channels = {64 // levels[i].shape[-1]: levels[i].shape[1] for i in encoder.selected}
    return f"{cfg['architecture']}.{cfg['tag']}", depths, channels


def _probe_batch() -> Any:
    """A one-sample batch with 4 queries (2 free, 2 occupied with labels), a depth target and
    2 render rays; no VFM targets."""
    from queryocc_pl.data import collate_samples
    from queryocc_pl.data.batch import QueryOccSample

    queries = torch.tensor([[2.0, 0, 0, 0], [4.0, 0, 0, 0], [10.0, 0, 0, 0], [10.1, 0, 0, 0]])
    ray = torch.tensor([0.0, 0, 0, 1, 0, 0, 0, 10.0])
    sample = QueryOccSample(
        images=torch.zeros(1, 3, 16, 16),
        intrinsics=torch.eye(3).unsqueeze(0),
        ego_SE3_cam=torch.eye(4).unsqueeze(0),
        cam_time_s=torch.zeros(1),
        queries=queries,
        occ=torch.tensor([0.0, 0.0, 1.0, 1.0]),
        sem=torch.tensor([-1, -1, 2, 3]),
        depth=torch.full((1, 1, 1), 10.0),
        dataset="probe",
        token="probe",
        render_rays=torch.stack([ray, ray]),
        render_sem=torch.tensor([2, 3]),
    )
    return collate_samples([sample])


def _probe_loss(module: Any) -> frozenset[str]:
    """The loss terms present in ``module``'s training loss of :func:`_probe_batch` (a zero
    8 x 8 BEV stands in for the encoded scene)."""
    from queryocc_pl.model.network import SceneEncoding

    c, d = module.network_config.hidden_dim, module.network.depth_bins_m.numel()
    bev = torch.zeros(1, c, 8, 8)
    scene = SceneEncoding(bev=bev, lifted_bev=bev, depth_logits=torch.zeros(1, 1, d, 1, 1))
    with torch.no_grad():
        result = module._loss(_probe_batch(), scene)
    return frozenset(name for name, present in result.present.items() if present)


#: timm's own constructor, and the last backbone :func:`_create_backbone_once` made with it
_TIMM_CREATE_MODEL: Final = timm.create_model
_LAST_BACKBONE: dict[str, Any] = {}


def _create_backbone_once(name: str, **kwargs: Any) -> Any:
    """``timm.create_model`` with its random initialisation done once per architecture in a
    row: ~2 s for ConvNeXt-Base (88M uniform draws, the bulk of a build), which the overlays of
    the LCS, cell-size, compression, VFM, rendering and source tables all keep. Each network
    gets its own deep copy; only the last backbone is kept (350 MB for ConvNeXt-Base)."""
    key = repr((name, sorted(kwargs.items())))
    if key not in _LAST_BACKBONE:
        _LAST_BACKBONE.clear()
        _LAST_BACKBONE[key] = _TIMM_CREATE_MODEL(name, **kwargs)
    return copy.deepcopy(_LAST_BACKBONE[key])


@functools.cache
def _built_model(model_yaml: str) -> BuiltModel:
    """The model block dumped in ``model_yaml``, built and probed (then dropped: ~24 networks
    would not fit in memory together)."""
    from queryocc_pl.model.lightning_module import QueryOccModule

    with mock.patch.object(timm, "create_model", _create_backbone_once):
        module = _instantiate("model", yaml.safe_load(model_yaml))
    assert isinstance(module, QueryOccModule)
    network = module.network
    grid_size, landing, lss_features = _probe_lcs(network.lcs)
    backbone, depths, channels = _probe_encoder(network.encoder)
    queries = torch.tensor([[[x_m, 0.0, 0.0, 0.0] for x_m in PROBE_X_M]])
    with torch.no_grad():
        query_u = network.decoder.query_code_inputs(queries)[0, :, 0].tolist()
        bev = torch.zeros(1, module.network_config.hidden_dim, 4, 4)
        outputs = network.decoder(bev, queries)
    return BuiltModel(
        network=module.network_config,
        n_params=sum(p.numel() for p in module.parameters()),
        grid_size=grid_size,
        landing=landing,
        query_u=dict(zip(PROBE_X_M, query_u, strict=True)),
        depth_bins_m=network.lcs.depth_bins_m.clone(),
        lss_features=lss_features,
        backbone=backbone,
        stage_depths=depths,
        stage_channels=channels,
        vfm_width=outputs.vfm.shape[-1] if outputs.vfm is not None else 0,
        loss_terms=_probe_loss(module),
        class_weight=module.loss.class_weight.clone(),
    )


def _model(path: Path) -> BuiltModel:
    return _built_model(yaml.safe_dump(_merged(path)["model"], sort_keys=True))


# ------------------------------------------------------------------ the built data, probed
#: one scene: the +-8 keyframes of the 4 s windows around its middle keyframe, at 2 Hz
WORLD_KEYFRAMES: Final[int] = 17
PROBE_KEYFRAME: Final[int] = 8
KEYFRAME_PERIOD_S: Final[float] = 0.5
#: the camera exposes 50 ms after its keyframe: a pseudo point carries its camera's time, a
#: lidar point its sweep's (the keyframe's), so a query's time names its keyframe and source
CAMERA_DELAY_S: Final[float] = 0.05
IMAGE_WH: Final[tuple[int, int]] = (320, 180)
FOCAL_PX: Final[float] = 160.0  # 90 degrees across the image
MAP_WH: Final[tuple[int, int]] = (128, 72)  # the pseudo-label maps, 1 / 2.5 of the image
#: z-depth of the left (ego +y) and the right (ego -y) half of every depth map, and of the
#: lidar points on the same two planes
NEAR_M: Final[float] = 10.0
FAR_M: Final[float] = 60.0
DYNAMIC_ID: Final[int] = TRAIN_CLASS_NAMES.index("car")  # every 10th pixel, the rest static
#: pseudo-label root (relative, as the configs give it) -> the static class of its cache
CACHES: Final[dict[str, int]] = {
    "data/nuscenes/pseudolabels": TRAIN_CLASS_NAMES.index("manmade"),
    "data/nuscenes/pseudolabels_grounded_sam2": TRAIN_CLASS_NAMES.index("vegetation"),
}
VFM_DIM: Final[int] = 16
LIDAR_POINTS: Final[int] = 4000  # per plane and sweep: dense at 10 m, sparse at 60 m
#: the sample's sizes: small enough for a CPU, with points_per_frame well below the 9216 pixels
#: of a map, so that the sampling strategies have a choice
PROBE_QUERIES: Final[int] = 4096
PROBE_POINTS: Final[int] = 300
NOISE_RAYS: Final[int] = 1024  # render rays observing the drawn pseudo points (noise probe)


def _world_index() -> Any:
    """The world's ``NuScenesIndex`` (paths relative to the world's root)."""
    from queryocc_pl.data.camera_info import CameraInfo
    from queryocc_pl.data.nuscenes_index import KeyframeInfo, NuScenesIndex

    ego_SE3_cam = np.eye(4)
    ego_SE3_cam[:3, :3] = EGO_R_CAM
    intrinsics = np.array(
        [[FOCAL_PX, 0.0, IMAGE_WH[0] / 2], [0.0, FOCAL_PX, IMAGE_WH[1] / 2], [0.0, 0.0, 1.0]]
    )
    keyframes = []
    for i in range(WORLD_KEYFRAMES):
        timestamp_us = round(i * KEYFRAME_PERIOD_S * 1e6)
        camera = CameraInfo(
            channel="CAM_FRONT",
            filename=f"samples/CAM_FRONT/kf{i:02d}.png",
            timestamp_us=timestamp_us + round(CAMERA_DELAY_S * 1e6),
            intrinsics=intrinsics,
            width_px=IMAGE_WH[0],
            height_px=IMAGE_WH[1],
            ego_SE3_cam=ego_SE3_cam,
            world_SE3_ego=np.eye(4),
        )
        keyframes.append(
            KeyframeInfo(
                token=f"kf{i:02d}",
                scene_name="scene-probe",
                index_in_scene=i,
                timestamp_us=timestamp_us,
                lidar_filename=f"samples/LIDAR_TOP/kf{i:02d}.pcd.bin",
                ego_SE3_lidar=np.eye(4),
                global_SE3_ego=np.eye(4),
                cameras=(camera,),
            )
        )
    return NuScenesIndex(
        dataroot="data/nuscenes",
        version="v1.0-probe",
        keyframes=keyframes,
        scenes={"scene-probe": list(range(WORLD_KEYFRAMES))},
    )


def _write_world(root: Path) -> None:
    """Images, lidar sweeps and both pseudo-label caches of :func:`_world_index` under ``root``."""
    import cv2

    from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache

    rng = np.random.default_rng(0)
    dataroot = root / "data" / "nuscenes"
    w, h = MAP_WH
    depth = np.where(np.arange(w) < w // 2, NEAR_M, FAR_M)[None].repeat(h, axis=0)
    dynamic = np.arange(w * h).reshape(h, w) % 10 == 0
    vfm = rng.standard_normal((h, w, VFM_DIM)).astype(np.float32)
    index = _world_index()
    for cache_root, static_id in CACHES.items():
        cache = PseudoLabelCache(root / cache_root)
        labels = np.where(dynamic, DYNAMIC_ID, static_id).astype(np.uint8)
        for info in index.keyframes:
            rel = info.cameras[0].filename
            cache.write_depth(rel, depth)
            cache.write_semantics(rel, labels)
            cache.write_vfm(rel, vfm)
        for product in ("depth", "semantics", "vfm"):
            cache.record(product, "ablation-probe", {}, len(index.keyframes))
    image = np.zeros((IMAGE_WH[1], IMAGE_WH[0], 3), dtype=np.uint8)
    for info in index.keyframes:
        path = dataroot / info.cameras[0].filename
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), image)
        # in view of the camera, on the planes of the depth maps (lidar frame = ego frame)
        near = np.stack(
            [
                np.full(LIDAR_POINTS, NEAR_M),
                rng.uniform(0.5, 9.5, LIDAR_POINTS),
                rng.uniform(-5.0, 5.0, LIDAR_POINTS),
            ],
            axis=1,
        )
        far = np.stack(
            [
                np.full(LIDAR_POINTS, FAR_M),
                rng.uniform(-59.0, -1.0, LIDAR_POINTS),
                rng.uniform(-30.0, 30.0, LIDAR_POINTS),
            ],
            axis=1,
        )
        points = np.concatenate([near, far])
        sweep = np.concatenate([points, np.zeros((len(points), 2))], axis=1).astype(np.float32)
        path = dataroot / info.lidar_filename
        path.parent.mkdir(parents=True, exist_ok=True)
        sweep.tofile(path)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ablation-world")
    _write_world(root)
    return root


@pytest.fixture
def in_world(world: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The world as the working directory: the configs' data paths are relative to it."""
    monkeypatch.chdir(world)
    return world


@functools.cache
def _datamodule(data_yaml: str) -> Any:
    return _instantiate("data", yaml.safe_load(data_yaml))


def _data_yaml(path: Path) -> str:
    return yaml.safe_dump(_merged(path)["data"], sort_keys=True)


@functools.cache
def _probe_sample(data_yaml: str, world: Path, render_rays: int | None = None) -> Any:
    """The world's middle keyframe through the ``NuScenesDataset`` that the datamodule of
    ``data_yaml`` configures (its ``_sample_config``), with :data:`PROBE_QUERIES` queries and
    :data:`PROBE_POINTS` points per frame (and ``render_rays``, when given)."""
    from queryocc_pl.data.nuscenes_dataset import NuScenesDataset

    assert Path.cwd() == world
    config = _datamodule(data_yaml)._sample_config("train")
    observer = {} if render_rays is None else {"render_rays": render_rays}
    supervision = replace(
        config.supervision, n_queries=PROBE_QUERIES, points_per_frame=PROBE_POINTS, **observer
    )
    dataset = NuScenesDataset(_world_index(), replace(config, supervision=supervision))
    return dataset[PROBE_KEYFRAME]


def _sample(path: Path, world: Path, render_rays: int | None = None) -> Any:
    return _probe_sample(_data_yaml(path), world, render_rays)


def _supervision(path: Path) -> dict[str, Any]:
    """The merged supervision block; of a dataset row, its evaluation (nuScenes) child's, the one
    with semantic pseudo-labels."""
    init_args = _merged(path)["data"]["init_args"]
    if "datasets" in init_args:
        init_args = init_args["datasets"][init_args["eval_dataset"]]["init_args"]
    return init_args["supervision"]


def _keyframe_offsets(time_s: torch.Tensor) -> torch.Tensor:
    """The window offset (keyframes from the input frame) of each query time."""
    return torch.round(time_s / KEYFRAME_PERIOD_S).long()


def _from_pseudo(time_s: torch.Tensor) -> torch.Tensor:
    """Whether each query time is a camera's (a pseudo point's), not a sweep's (lidar)."""
    return (time_s - _keyframe_offsets(time_s) * KEYFRAME_PERIOD_S) > CAMERA_DELAY_S / 2


@functools.cache
def _large_frame() -> Any:
    """One frame of 640 x 480 pixels at 20 m: more valid pixels than any ``points_per_frame``."""
    from queryocc_pl.supervision.frame import FrameObservation

    w, h = 640, 480
    ego_SE3_cam = torch.eye(4)
    ego_SE3_cam[:3, :3] = torch.from_numpy(EGO_R_CAM).float()
    intrinsics = torch.tensor([[w / 2, 0.0, w / 2], [0.0, w / 2, h / 2], [0.0, 0.0, 1.0]])
    static_id = CACHES["data/nuscenes/pseudolabels"]
    return FrameObservation(
        time_s=0.0,
        ego_SE3_cam=ego_SE3_cam[None],
        intrinsics=intrinsics[None],
        image_hw=[(h, w)],
        cam_time_s=torch.zeros(1),
        depth_m=[np.full((h, w), 20.0, dtype=np.float32)],
        semantics=[np.full((h, w), static_id, dtype=np.uint8)],
    )


# ------------------------------------------------------------------ the configs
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


@pytest.mark.parametrize("path", _params(ABLATIONS))
def test_overlay_sets_its_values_and_keeps_the_rest(path: Path) -> None:
    merged, recipe, overlay = _merged(path), _recipe(), _overlay(path)
    overlay_leaves = _leaves(overlay)
    for key, value in overlay_leaves.items():
        assert _given_in(_lookup(merged, key), value), f"{'.'.join(key)}: {_lookup(merged, key)!r}"
    replaced = {"model"} if _gives_model_file(path) else set()
    if _replaces_data(path):  # another class_path: the recipe's data block is replaced
        replaced.add("data")
    recipe_leaves, merged_leaves = _leaves(recipe), _leaves(merged)
    kept = {k for k in recipe_leaves if k not in overlay_leaves and k[0] not in replaced}
    changed = {k: merged_leaves.get(k) for k in kept if merged_leaves.get(k) != recipe_leaves[k]}
    assert not changed, f"values the overlay does not set changed: {changed}"
    differs = [k for k in merged_leaves if merged_leaves[k] != recipe_leaves.get(k)]
    assert differs, f"{path.name} changes nothing of configs/queryocc.yaml"


@pytest.mark.parametrize("path", _params(ABLATIONS))
def test_overlay_instantiates(path: Path) -> None:
    from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
    from queryocc_pl.supervision.config import SupervisionConfig

    merged, overlay = _merged(path), _overlay(path)
    datamodule = _datamodule(_data_yaml(path))
    children = getattr(datamodule, "datasets", None)
    if children is None:
        assert isinstance(datamodule, NuScenesDataModule)
        children = [datamodule]
        for key, value in _leaves(overlay.get("data", {}).get("init_args", {})).items():
            target = datamodule.supervision if key[0] == "supervision" else datamodule
            got = getattr(target, key[-1])
            assert (list(got) if isinstance(got, tuple) else got) == value, ".".join(key)
    else:  # a dataset row: its children (test_dataset_rows_mix_their_datasets probes them)
        assert isinstance(children[datamodule.eval_dataset], NuScenesDataModule)
    for child in children:
        assert isinstance(child.supervision, SupervisionConfig)
    supervision = children[0].supervision

    built = _model(path)
    network = built.network
    assert built.n_params > 1_000_000
    for key, value in _leaves(overlay.get("model", {}).get("init_args", {})).items():
        if key[0] != "network":
            continue
        got = network
        for name in key[1:]:
            got = getattr(got, name)
        assert (list(got) if isinstance(got, tuple) else got) == value, ".".join(key)
    init_args = merged["model"]["init_args"]
    for child in children:
        assert child.supervision.depth_stride == network.encoder.feature_stride
    assert any(child.supervision.use_vfm for child in children) == (network.decoder.vfm_dim > 0)
    expected_weights = "lidar" if supervision.uses_lidar else "pseudo"
    assert init_args["class_weights"] == expected_weights


@pytest.mark.slow
def test_console_script_prints_the_merged_config() -> None:
    path = CONSOLE_RUN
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


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(name, marks=() if ABLATION_DIR / f"{name}.yaml" in FAST_OVERLAYS else _SLOW)
        for name in sorted(EXPECTED)
    ],
)
def test_overlay_values_follow_the_paper(name: str) -> None:
    merged = _merged(ROOT / "configs" / "ablations" / f"{name}.yaml")
    for key, value in EXPECTED[name].items():
        assert _lookup(merged, tuple(key.split("."))) == value, key
    # the recipe itself: no noise, clamping (it is contracted), no range
    recipe = _recipe()
    assert _lookup(recipe, (*_SUP.split(".")[:-1], "label_flip_fraction")) == 0.0
    assert _lookup(recipe, (*_SUP.split(".")[:-1], "inverse_depth_noise_std")) == 0.0
    assert _lookup(recipe, (*_LCS.split(".")[:-1], "out_of_range")) == "clamp"


# ------------------------------------------------------------------ the probes
def test_every_overlay_setting_has_a_probe() -> None:
    used = set()
    for path in ABLATIONS:
        settings = _settings(path)
        assert settings, f"{path.name} sets nothing"
        for key in settings:
            probes = {test for prefix, test in PROBES.items() if key.startswith(prefix)}
            assert probes, f"{path.name}: {key} has no probe in PROBES"
            used |= probes
    assert used == set(PROBES.values())
    for test in used:
        assert callable(globals().get(test)), test


def _grid_unit(x_m: float, lcs: dict[str, Any]) -> float | None:
    """Reference: the unit grid coordinate of ego ``x_m`` (eq. 2, or the linear map of
    ``+-range_m``, clamped to the border or None = dropped beyond it)."""
    if lcs["contraction"]:
        k = x_m / lcs["k_hr_m"]
        beta = lcs["beta"]
        return beta * k if abs(k) <= 1 else math.copysign(1 - (1 - beta) / abs(k), k)
    range_m = lcs["range_m"]
    if -range_m <= x_m < range_m:
        return x_m / range_m
    return None if lcs["out_of_range"] == "drop" else math.copysign(1.0, x_m)


def _cell(u: float, grid_size: int) -> int:
    """Reference: the cell of unit coordinate ``u`` (``grid_sample``'s convention)."""
    return min(math.floor((u + 1.0) * grid_size / 2), grid_size - 1)


#: what the splat does with the feature pixel at 60 m, by the paper's rows (docs/ablations.md)
FAR_FEATURE: Final[dict[str, str]] = {
    "lcs-lss": "dropped",  # short range: "far away features ... are excluded"
    "lcs-loglin": "dropped",
    "lcs-loglin-longsup": "border",  # "mapped to the BEV boundary"
}


@pytest.mark.parametrize("path", _setting(_LCS), ids=_name)
def test_lcs_splats_and_decodes_probe_points_where_its_grid_says(path: Path) -> None:
    lcs = _merged(path)["model"]["init_args"]["network"]["lcs"]
    built, grid_size = _model(path), lcs["grid_size"]
    assert built.grid_size == grid_size
    for x_m in PROBE_X_M:
        u = _grid_unit(x_m, lcs)
        cell = None if u is None else (_cell(u, grid_size), _cell(0.0, grid_size))
        assert built.landing[x_m] == cell, f"splat of x = {x_m} m (u {u})"
        # the decoder reads the grid as the splat wrote it (beyond a linear grid: its border)
        u_query = math.copysign(1.0, x_m) if u is None else u
        assert built.query_u[x_m] == pytest.approx(u_query, abs=1e-6), f"query at x = {x_m} m"
    near, far = (built.landing[x_m] for x_m in PROBE_X_M)
    assert near is not None
    assert near[0] < grid_size - 1
    fate = "dropped" if far is None else "border" if far[0] == grid_size - 1 else "contracted"
    assert fate == FAR_FEATURE.get(_name(path), "contracted"), built.landing


@pytest.mark.parametrize("path", _setting(_LCS), ids=_name)
def test_lcs_depth_bins_and_point_features(path: Path) -> None:
    lcs = _merged(path)["model"]["init_args"]["network"]["lcs"]
    built = _model(path)
    bins = built.depth_bins_m.double()
    assert bins.numel() == lcs["n_depth_bins"]
    assert float(bins[0]) == pytest.approx(lcs["d_min_m"])
    if lcs["depth_bins"] == "uniform":  # LSS: 1..45 m evenly
        expected = torch.linspace(lcs["d_min_m"], lcs["d_max_m"], lcs["n_depth_bins"])
        assert torch.allclose(bins, expected.double(), atol=1e-4)
    else:  # eq. 1: uniform up to d_near, growing steps to d_far, then the infinity bin
        near = bins[bins < lcs["d_near_m"] - 1e-4]
        assert torch.allclose(near.diff(), near.diff()[:1].expand(near.numel() - 1), atol=1e-4)
        assert float((bins - lcs["d_near_m"]).abs().min()) < 1e-4
        far = bins[(bins >= lcs["d_near_m"] - 1e-4) & (bins <= lcs["d_far_m"] + 1e-4)]
        assert bool((far.diff().diff() > 0).all()), far
        assert bins[-2:].tolist() == pytest.approx([lcs["d_far_m"], lcs["infinity_m"]])
    # LSS's p_d * eps sums to eps over the bins; the point encoding P is another map
    assert built.lss_features == (not lcs["point_encoding"])


def _row(path: Path) -> str:
    """The row name an overlay's header gives (``# row: "ResNet18"`` -> ``ResNet18``)."""
    line = next(li for li in path.read_text().splitlines() if li.startswith("# row: "))
    return line.removeprefix("# row: ").strip().strip('"')


@pytest.mark.parametrize("path", _setting("model.init_args.network.encoder.backbone"), ids=_name)
def test_encoder_is_the_named_timm_backbone(path: Path) -> None:
    name = _merged(path)["model"]["init_args"]["network"]["encoder"]["backbone"]
    architecture = name.split(".")[0]
    # the paper's row ("ConvNeXt-Tiny", "ResNet101"); the recipe is the ConvNeXt-Base row
    row = "ConvNeXt-Base" if path == RECIPE else _row(path)
    assert architecture == row.lower().replace("-", "_")
    depths, channels = BACKBONES[architecture]
    built = _model(path)
    assert built.backbone == name
    assert built.stage_depths == depths
    assert built.stage_channels == dict(zip((8, 16, 32), channels, strict=True))


@pytest.mark.parametrize(
    "path",
    [
        p
        for p in _setting("model.init_args.network.decoder.vfm_dim", _SUP + "use_vfm")
        if not _replaces_data(p.values[0])  # the dataset rows: their own test
    ],
    ids=_name,
)
def test_vfm_rows_decode_and_load_vfm_features(path: Path, in_world: Path) -> None:
    vfm_dim = _merged(path)["model"]["init_args"]["network"]["decoder"]["vfm_dim"]
    assert vfm_dim == (0 if path == RECIPE else 16)  # 16 as configs/model/queryocc_plus.yaml
    assert _model(path).vfm_width == vfm_dim
    sample = _sample(path, in_world)
    if not vfm_dim:
        assert sample.vfm is None
        return
    assert sample.vfm is not None
    assert sample.vfm.shape == (PROBE_QUERIES, VFM_DIM)
    assert sample.vfm_mask.tolist() == sample.occ.bool().tolist()  # a feature per positive
    assert float(sample.vfm[sample.vfm_mask].abs().mean()) > 0.1


#: the loss terms of a batch with queries and rays, per supervision mode
MODE_TERMS: Final[dict[str, set[str]]] = {
    "query": {"occ", "sem", "depth"},
    "rendering": {"depth", "render_depth", "render_sem"},  # the depth-bin loss stays on
    "query+rendering": {"occ", "sem", "depth", "render_depth", "render_sem"},
}


@pytest.mark.parametrize(
    "path", _setting("model.init_args.supervision_mode", _SUP + "render_rays"), ids=_name
)
def test_supervision_mode_takes_its_losses_and_rays(path: Path, in_world: Path) -> None:
    mode = _merged(path)["model"]["init_args"]["supervision_mode"]
    assert _model(path).loss_terms == MODE_TERMS[mode]
    sample, rays = _sample(path, in_world), _supervision(path)["render_rays"]
    assert (rays > 0) == (mode != "query")
    if not rays:
        assert sample.render_rays is None
        return
    assert sample.render_rays.shape == (rays, 8)
    # rays of the window's pseudo points: at their camera's time, to the 10 m / 60 m surfaces
    assert bool(_from_pseudo(sample.render_rays[:, 6]).all())
    z_m = sample.render_rays[:, 7] * sample.render_rays[:, 3]
    near = (z_m - NEAR_M).abs() < 1e-3
    assert bool((near | ((z_m - FAR_M).abs() < 1e-2)).all())
    assert 0.3 < float(near.float().mean()) < 0.7


@pytest.mark.parametrize(
    "path", _setting("model.init_args.class_weights", _SUP + "source"), ids=_name
)
def test_class_weights_follow_the_supervision_source(path: Path) -> None:
    from queryocc_pl.supervision.class_weights import class_weights

    lidar = _supervision(path)["source"] in ("lidar", "union")  # the supplement: lidar table
    weights = _model(path).class_weight
    assert torch.equal(weights, class_weights("lidar" if lidar else "pseudo"))
    assert not torch.equal(weights, class_weights("pseudo" if lidar else "lidar"))


@pytest.mark.parametrize("path", _setting(_SUP + "source"), ids=_name)
def test_supervision_source_gives_the_points(path: Path, in_world: Path) -> None:
    sample = _sample(path, in_world)
    pseudo_share = float(_from_pseudo(sample.queries[sample.occ == 1, 3]).float().mean())
    source = _supervision(path)["source"]
    if source == "pseudo":
        assert pseudo_share == 1.0
    elif source == "lidar":
        assert pseudo_share == 0.0
    else:  # union: up to points_per_frame of each
        assert 0.3 < pseudo_share < 0.7


def _dynamic_share(sample: Any) -> float:
    sem = sample.sem[sample.occ == 1]
    return float(torch.isin(sem[sem >= 0], torch.tensor(DYNAMIC_TRAIN_IDS)).float().mean())


def _far_share(sample: Any) -> float:
    return float((sample.queries[sample.occ == 1, 0] > (NEAR_M + FAR_M) / 2).float().mean())


def _weighted_draw_share(share: float, factor: float, n: int, total: int) -> float:
    """Reference: the expected share of the heavy points among ``n`` of ``total`` drawn without
    replacement by weight (``share`` of them ``factor`` times as heavy), as Efraimidis-Spirakis
    keys ``u ** (1 / w)`` above the threshold ``tau`` that keeps ``n`` points on average."""
    heavy, light = share * total, (1 - share) * total
    lo, hi = 0.0, 1.0
    for _ in range(60):  # bisect: the expected count kept falls as tau rises
        tau = (lo + hi) / 2
        kept = heavy * (1 - tau**factor) + light * (1 - tau)
        lo, hi = (tau, hi) if kept > n else (lo, tau)
    return heavy * (1 - tau**factor) / n


@pytest.mark.parametrize("path", _setting(_SUP + "strategy", _SUP + "dynamic_factor"), ids=_name)
def test_sampling_strategy_reweights_the_points(path: Path, in_world: Path) -> None:
    supervision, sample = _supervision(path), _sample(path, in_world)
    dynamic, far = _dynamic_share(sample), _far_share(sample)
    if supervision["strategy"] == "dynamic":
        # 10 % dynamic points, each `factor` times as likely to be kept as a static one
        total = MAP_WH[0] * MAP_WH[1] if supervision["source"] == "pseudo" else 2 * LIDAR_POINTS
        expected = _weighted_draw_share(0.1, supervision["dynamic_factor"], PROBE_POINTS, total)
        assert dynamic == pytest.approx(expected, abs=0.04), (expected, dynamic)
    elif supervision["strategy"] == "voxel":
        # uniform over 0.4 m voxels: the dense 10 m plane holds many points per voxel, the
        # sparse 60 m one about one, so the far points gain their share of the voxels
        assert far > 0.65, far
    else:
        assert supervision["strategy"] == "uniform"
        assert dynamic == pytest.approx(0.1, abs=0.03)
        assert far == pytest.approx(0.5, abs=0.06)


@pytest.mark.parametrize("path", _setting(_SUP + "max_range_m"), ids=_name)
def test_queries_stay_within_max_range(path: Path, in_world: Path) -> None:
    sample, max_range_m = _sample(path, in_world), _supervision(path)["max_range_m"]
    reach_m = sample.queries[:, :2].abs().amax(dim=1)
    assert sample.queries.shape[0] == PROBE_QUERIES
    if max_range_m is None:  # long supervision: the 60 m surface gives positives
        assert float(reach_m[sample.occ == 1].max()) > FAR_M - 1
        return
    assert float(reach_m.max()) <= max_range_m + 1e-4
    # the near part of a far point's ray still gives negatives (beyond the 10 m surface)
    assert bool((sample.queries[sample.occ == 0, 0] > NEAR_M + 1).any())
    assert bool((sample.occ == 1).any())


def _window(path: Path) -> set[int]:
    """The keyframe offsets of a temporal-window row by its name (docs/ablations.md: the window
    ``w`` in seconds on each supervised side, 2 keyframes per second); the recipe's -3..+3."""
    if path == RECIPE:
        return set(range(-3, 4))
    parts = path.stem.split("-")
    keyframes = round(float(parts[-1].removesuffix("s")) / KEYFRAME_PERIOD_S)
    return set(range(0 if parts[1] == "fwd" else -keyframes, keyframes + 1))


@pytest.mark.parametrize("path", _setting(_SUP + "offsets"), ids=_name)
def test_window_supervises_its_keyframes(path: Path, in_world: Path) -> None:
    sample = _sample(path, in_world)
    offsets = _keyframe_offsets(sample.queries[:, 3])
    assert set(offsets.tolist()) == _window(path)
    assert bool(_from_pseudo(sample.queries[:, 3]).all())


@pytest.mark.parametrize(
    "path", _setting(_SUP + "inverse_depth_noise_std", _SUP + "label_flip_fraction"), ids=_name
)
def test_noise_perturbs_the_loaded_depth_and_labels(path: Path, in_world: Path) -> None:
    supervision = _supervision(path)
    std, flip = supervision["inverse_depth_noise_std"], supervision["label_flip_fraction"]
    # rays to a uniform subset of the drawn pseudo points observe the depth and labels loaded
    sample = _sample(path, in_world, render_rays=NOISE_RAYS)
    rays = sample.render_rays
    z_m = rays[:, 7] * rays[:, 3]  # z-depth of the camera looking along ego +x
    near = rays[:, 4] > 0  # the left half of the maps, at 10 m: the noise never empties it
    residual = 1.0 / z_m[near].double() - 1.0 / NEAR_M
    if std == 0:
        assert float(residual.abs().max()) < 1e-6
    else:
        assert float(residual.std()) == pytest.approx(std, rel=0.15)
        assert abs(float(residual.mean())) < 4 * std / math.sqrt(residual.numel())
    # a flip goes to one of the 14 other classes, so 13 / 14 of them leave {static, car}
    static_id = CACHES["data/nuscenes/pseudolabels"]
    wrong = ~torch.isin(sample.render_sem, torch.tensor([static_id, DYNAMIC_ID]))
    expected = flip * 13 / 14
    tolerance = 4 * math.sqrt(expected * (1 - expected) / NOISE_RAYS) + 1e-9
    assert float(wrong.float().mean()) == pytest.approx(expected, abs=tolerance)
    # the depth targets of the input camera read the noisy maps too
    targets = set(sample.depth.unique().tolist())
    assert (targets <= {0.0, NEAR_M, FAR_M}) == (std == 0), sorted(targets)[:8]


@pytest.mark.parametrize("path", _setting("data.init_args.pseudolabel_root"), ids=_name)
def test_pseudolabel_root_is_the_cache_read(path: Path, in_world: Path) -> None:
    root = _merged(path)["data"]["init_args"]["pseudolabel_root"]
    sample = _sample(path, in_world)
    labels = set(sample.sem[sample.occ == 1].tolist())
    assert labels == {CACHES[root], DYNAMIC_ID}


def _resolution(path: Path) -> tuple[int, int]:
    """``(H, W)`` of a resolution row by its name (``resolution-main-256x704``); the recipe's
    224 x 704."""
    if path == RECIPE:
        return 224, 704
    h, w = path.stem.rsplit("-", 1)[1].split("x")
    return int(h), int(w)


@pytest.mark.parametrize("path", _setting("data.init_args.image_size"), ids=_name)
def test_image_size_is_the_network_input(path: Path, in_world: Path) -> None:
    h, w = _resolution(path)
    sample = _sample(path, in_world)
    assert sample.images.shape == (1, 3, h, w)
    assert sample.depth.shape == (1, h // 16, w // 16)  # the depth head's cells
    # resized to cover the input, then cropped to the centre columns and the bottom rows
    scale = max(w / IMAGE_WH[0], h / IMAGE_WH[1])
    crop_left_px = (round(IMAGE_WH[0] * scale) - w) // 2
    crop_top_px = round(IMAGE_WH[1] * scale) - h
    expected = [FOCAL_PX * scale, IMAGE_WH[0] / 2 * scale - crop_left_px]
    expected.append(IMAGE_WH[1] / 2 * scale - crop_top_px)
    got = sample.intrinsics[0, [0, 0, 1], [0, 2, 2]].tolist()
    assert got == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize("path", _setting(_SUP + "points_per_frame"), ids=_name)
def test_points_per_frame_are_kept(path: Path) -> None:
    from queryocc_pl.supervision.builder import build_supervision

    # the row's name: subsampling-25k -> 25000 points per frame (the recipe: 30k)
    expected = 30_000 if path == RECIPE else int(path.stem.rsplit("-", 1)[1][:-1]) * 1000
    supervision = replace(_datamodule(_data_yaml(path)).supervision, offsets=(0,), n_queries=64)
    frame = _large_frame()
    targets = build_supervision(
        [frame],
        current=0,
        input_ego_SE3_cam=frame.ego_SE3_cam,
        input_intrinsics=frame.intrinsics,
        input_hw=frame.image_hw[0],
        config=supervision,
        generator=torch.Generator().manual_seed(0),
    )
    assert targets.num_points == expected


# ------------------------------------------------------------------ the dataset rows
#: the rows of tab:ablations:datasets and tab:datasets-pseudo: MixedDataModule overlays
DATASET_ROWS: Final[list[Path]] = [p for p in ABLATIONS if _replaces_data(p)]
#: the row their tables add data to (the nuScenes-only figures 22.9 / 19.4 / 48.3)
PCD_LIDAR: Final[Path] = ABLATION_DIR / "pcd-source-lidar.yaml"
#: thousands of training keyframes per epoch, the rows' weights (docs/ablations.md): nuScenes
#: train, AV2 Sensor train (700 logs of ~15.5 s at 2 Hz), NAVSIM navtrain
TRAIN_KEYFRAMES_K: Final[dict[str, float]] = {"nuscenes": 28.13, "av2": 21.7, "nuplan": 103.3}
#: row -> its datasets (by dataset_name, nuScenes first) and what the others supervise besides
#: lidar occupancy: VFM features (tab:ablations:datasets) or semantic pseudo-labels
#: (tab:datasets-pseudo, "lidar-derived pseudo point clouds")
DATASET_ROW_MIX: Final[dict[str, tuple[tuple[str, ...], str]]] = {
    "data-nusc-av2": (("nuscenes", "av2"), "vfm"),
    "data-nusc-nuplan": (("nuscenes", "nuplan"), "vfm"),
    "data-nusc-av2-nuplan": (("nuscenes", "av2", "nuplan"), "vfm"),
    "data-nusc-av2-pseudo": (("nuscenes", "av2"), "semantics"),
}


def test_every_dataset_row_has_an_overlay() -> None:
    assert sorted(p.stem for p in DATASET_ROWS) == sorted(DATASET_ROW_MIX)


@pytest.mark.parametrize("path", _params(DATASET_ROWS))
def test_dataset_rows_mix_their_datasets(path: Path, tmp_path: Path) -> None:
    from queryocc_pl.data.av2_datamodule import AV2DataModule
    from queryocc_pl.data.mixed_datamodule import MixedDataModule
    from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
    from queryocc_pl.data.nuplan_db import read_log_list
    from queryocc_pl.data.nuscenes_datamodule import NuScenesDataModule
    from queryocc_pl.supervision.class_weights import class_weights

    names, targets = DATASET_ROW_MIX[path.stem]
    data = _merged(path)["data"]["init_args"]
    # the nuScenes child is the recipe's data block with the lidar row's source, nothing else
    nuscenes = data["datasets"][0]
    assert nuscenes == _merged(PCD_LIDAR)["data"]
    restated = copy.deepcopy(_recipe()["data"])
    restated["init_args"]["supervision"]["source"] = "lidar"
    assert nuscenes == restated
    assert data["eval_dataset"] == 0

    datamodule = _datamodule(_data_yaml(path))
    assert isinstance(datamodule, MixedDataModule)
    assert [child.dataset_name for child in datamodule.datasets] == list(names)
    kinds = {"nuscenes": NuScenesDataModule, "av2": AV2DataModule, "nuplan": NuPlanDataModule}
    for child, name in zip(datamodule.datasets, names, strict=True):
        assert type(child) is kinds[name]
    # weights proportional to the keyframes per epoch; an epoch is every set once
    assert datamodule.weights == [TRAIN_KEYFRAMES_K[name] for name in names]
    assert datamodule.samples_per_epoch is None
    recipe = _recipe()["data"]["init_args"]
    assert (datamodule.batch_size, datamodule.num_workers) == (
        recipe["batch_size"],
        recipe["num_workers"],
    )

    base = datamodule.datasets[0]._sample_config("train")
    for child in datamodule.datasets[1:]:
        options = child._sample_config("train")
        sup = options.supervision
        assert options.image_hw == base.image_hw
        same = ("n_queries", "offsets", "points_per_frame", "depth_stride")
        assert [getattr(sup, k) for k in same] == [getattr(base.supervision, k) for k in same]
        assert child.keyframe_hz == 2.0  # nuScenes' rate: the same 3 s window either side
        assert sup.source == "lidar"
        expected = (True, False) if targets == "semantics" else (False, True)
        assert (sup.use_semantics, sup.use_vfm) == expected
        # the cache is named, so a missing one fails the set-up (not silently no targets)
        assert options.pseudolabel_root == str(Path(child.root) / "pseudolabels")
    built = _model(path)
    assert built.vfm_width == (16 if targets == "vfm" else 0)
    assert torch.equal(built.class_weight, class_weights("lidar"))

    for child in datamodule.datasets:
        if isinstance(child, NuPlanDataModule):
            # the NAVSIM logs: navtrain's scene filter over trainval, its log_names read
            assert child.db_dirs["train"] == "splits/trainval"
            assert Path(child.logs["train"]).name == "navtrain.yaml"
            scene_filter = tmp_path / "navtrain.yaml"
            scene_filter.write_text(
                "_target_: navsim.common.dataclasses.SceneFilter\nnum_history_frames: 4\n"
                "log_names:\n  - '2021.10.05.07.49.39_veh-52_00934_01406'\n"
                "  - '2021.07.09.02.42.50_veh-35_00038_02629'\ntokens:\n  - 'a1b2c3'\n"
            )
            assert read_log_list(scene_filter) == [
                "2021.10.05.07.49.39_veh-52_00934_01406",
                "2021.07.09.02.42.50_veh-35_00038_02629",
            ]
