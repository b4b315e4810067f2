"""``queryocc-prep``: build a pseudo-label cache (depth, semantics, VFM features), resumably.

Every labelling subcommand takes its dataset from a training config (``--config FILE [--config
OVERLAY] [--dataset NAME_OR_INDEX] [--stage ...]``) or explicitly (``--dataroot ROOT
[--dataset-kind nuscenes|av2|nuplan|rig]`` with ``--version [--split | --scenes]`` for nuScenes,
``--split --logs`` for AV2, nuPlan and rig logs; :mod:`queryocc_pl.cli.prep_dataset`), and ``[--out
CACHE_DIR] [--limit N]`` (``--out`` defaults to the cache the datamodule reads). It shows a
progress bar, skips entries that exist (a rerun after a kill redoes nothing), writes atomically,
records itself and the dataset kind in ``CACHE_DIR/manifest.json`` (a cache of another kind is
refused) and prints a JSON summary.
``depth``, ``semantics`` and ``vfm`` split over processes with ``--shard K/N`` (N concurrent
commands on one ``--out``, e.g. a SLURM array with ``--shard auto``; the finished cache equals one
unsharded run's, see :mod:`queryocc_pl.pseudolabels.runner`).

    queryocc-prep depth --provider lidar|metric3d ...
    queryocc-prep semantics --provider lidarseg|grounded_sam|grounded_sam2 ...
    queryocc-prep vfm --provider dinov3 ...
    queryocc-prep import gaussianflowocc --depth-dir D --semantics-dir S ...
    queryocc-prep convert --cache DIR [--workers N] [--keep-raster]
    queryocc-prep frequencies --cache DIR [--source pseudo|lidar]

Heavy packages (torch hub models, timm, GroundedSAM, SAM 2) are imported only by the chosen
command.
Exit status: 0 on success, 2 with a one-line error on stderr (bad arguments, missing inputs, an
``--out`` folder that cannot be written).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from queryocc_pl.atomic_io import atomic_write_text, folder_write_problem
from queryocc_pl.cli import prep_dataset
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.pseudolabels.dataset_images import DatasetImages
from queryocc_pl.pseudolabels.images import (
    ImageRecord,
    PrepError,
    refuse_distorted,
    select_images,
)
from queryocc_pl.pseudolabels.runner import ProductSpec, Shard, run_resumable

#: the dataset kind of the explicit form without ``--dataset-kind``
DATASET_NAME = "nuscenes"
#: the subcommands that label a dataset's images (and take the dataset options)
LABELLING: tuple[str, ...] = ("depth", "semantics", "vfm", "import")


def _add_dataset_arguments(parser: argparse.ArgumentParser, scale: bool = True) -> None:
    group = parser.add_argument_group("dataset and cache")
    group.add_argument(
        "--dataroot",
        help="dataset root: nuScenes (holds samples/, v1.0-*/), AV2, nuPlan or rig logs (logs/)",
    )
    group.add_argument(
        "--version", default="v1.0-trainval", help="nuScenes table version, e.g. v1.0-mini"
    )
    which = group.add_mutually_exclusive_group()
    which.add_argument(
        "--split",
        help="nuScenes: devkit split (train, val, mini_train, ...); av2: split folder (train, "
        "val, test; default all); nuplan: database folder (default every splits/*); rig: a "
        "stage of splits.json (train, val, test; default all)",
    )
    which.add_argument("--scenes", nargs="+", metavar="SCENE", help="nuScenes: scene names")
    prep_dataset.add_arguments(group)
    group.add_argument(
        "--out", help="cache folder (created if needed; default: the one the datamodule reads)"
    )
    group.add_argument("--limit", type=int, help="process only the first N items")
    if scale:
        group.add_argument(
            "--scale", type=float, default=1.0, help="stored resolution / image resolution, (0, 1]"
        )
    group.add_argument("--overwrite", action="store_true", help="recompute existing entries")
    group.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    group.add_argument(
        "--shard",
        metavar="K/N",
        help="process shard K (0-based) of N, one of N concurrent processes on one --out "
        "(depth, semantics, vfm); 'auto' reads torchrun's RANK/WORLD_SIZE or a SLURM array's task id",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="queryocc-prep", description=__doc__.splitlines()[0])
    add_common_arguments(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    depth = sub.add_parser("depth", help="metric depth maps: projected lidar or Metric3D v2")
    depth.add_argument("--provider", required=True, choices=["lidar", "metric3d"])
    _add_dataset_arguments(depth)
    lidar = depth.add_argument_group("--provider lidar")
    lidar.add_argument(
        "--sweeps", type=int, default=0, help="K sweeps before and after the keyframe"
    )
    lidar.add_argument("--min-range-m", type=float, default=1.0, help="drop ego-body returns")
    m3d = depth.add_argument_group("--provider metric3d")
    m3d.add_argument("--weights", help="Metric3D checkpoint, e.g. metric_depth_vit_large_800k.pth")
    m3d.add_argument("--repo", help="local clone of github.com/YvanYin/Metric3D (has hubconf.py)")
    m3d.add_argument(
        "--model",
        default="metric3d_vit_large",
        help="metric3d_vit_small | metric3d_vit_large | metric3d_vit_giant2",
    )
    m3d.add_argument("--device", default="auto", help="auto = cuda if available")

    sem = sub.add_parser(
        "semantics", help="semantic maps: nuScenes-lidarseg, GroundedSAM or GroundedSAM 2"
    )
    sem.add_argument(
        "--provider", required=True, choices=["lidarseg", "grounded_sam", "grounded_sam2"]
    )
    _add_dataset_arguments(sem)
    gsam = sem.add_argument_group("--provider grounded_sam and grounded_sam2")
    gsam.add_argument("--grounding-dino-config", help="GroundingDINO_SwinB_cfg.py")
    gsam.add_argument("--grounding-dino-weights", help="groundingdino_swinb_cogcoor.pth")
    gsam.add_argument("--sam-weights", help="grounded_sam: sam_vit_h_4b8939.pth")
    gsam.add_argument("--sam-type", default="vit_h", help="grounded_sam: vit_h | vit_l | vit_b")
    gsam.add_argument("--sam2-checkpoint", help="grounded_sam2: sam2.1_hiera_large.pt")
    gsam.add_argument(
        "--sam2-config",
        default="configs/sam2.1/sam2.1_hiera_l.yaml",
        help="grounded_sam2: the checkpoint's config name in the sam2 package",
    )
    gsam.add_argument(
        "--sam2-override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="grounded_sam2: a Hydra override of the SAM 2 config (repeatable)",
    )
    gsam.add_argument("--device", default="auto", help="auto = cuda if available")
    sem.add_argument(
        "--min-range-m", type=float, default=1.0, help="lidarseg: drop ego-body returns"
    )

    vfm = sub.add_parser("vfm", help="DINOv3 features reduced by PCA")
    vfm.add_argument("--provider", default="dinov3", choices=["dinov3"])
    _add_dataset_arguments(vfm, scale=False)
    vfm.add_argument("--weights", help="local timm/Meta DINOv3 checkpoint (default: hub cache)")
    vfm.add_argument("--model", default="vit_base_patch16_dinov3.lvd1689m", help="timm model name")
    vfm.add_argument("--model-kwargs", default="{}", help="JSON of extra timm.create_model args")
    vfm.add_argument("--dim", type=int, default=16, help="PCA dimensions")
    vfm.add_argument("--pca-samples", type=int, default=200, help="images the PCA is fitted on")
    vfm.add_argument("--patches-per-image", type=int, default=1024, help="PCA patches per image")
    vfm.add_argument("--input-size", type=int, nargs=2, default=[448, 800], metavar=("H", "W"))
    vfm.add_argument("--device", default="auto", help="auto = cuda if available")

    imp = sub.add_parser("import", help="convert published caches (GaussianFlowOcc)")
    imp_sub = imp.add_subparsers(dest="source", required=True, metavar="SOURCE")
    gfo = imp_sub.add_parser("gaussianflowocc", help="Metric3D + GroundedSAM .npy per sample")
    _add_dataset_arguments(gfo)
    gfo.add_argument("--depth-dir", help="their metric_3d_nusc folder")
    gfo.add_argument("--semantics-dir", help="their grounded_sam_nusc folder")
    gfo.add_argument("--skip-missing", action="store_true", help="skip samples without files")

    conv = sub.add_parser(
        "convert", help="rewrite a raster (version-1) cache in the shuffled layout, in place"
    )
    conv.add_argument("--cache", required=True, help="cache folder (its manifest.json)")
    conv.add_argument("--workers", type=int, default=1, help="processes converting entries")
    conv.add_argument(
        "--keep-raster", action="store_true", help="keep the raster files after the switch"
    )
    conv.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    freq = sub.add_parser("frequencies", help="class frequencies and loss weights of a cache")
    freq.add_argument("--cache", required=True, help="cache folder")
    freq.add_argument(
        "--source", default="pseudo", choices=["pseudo", "lidar"], help="reference table"
    )
    freq.add_argument("--json-out", help="also write the JSON here")
    return parser


def _device(name: str) -> str:
    if name != "auto":
        return name
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _run_images(
    args: argparse.Namespace,
    product: str,
    spec: ProductSpec,
    compute: Callable[[ImageRecord], np.ndarray],
    images: list[ImageRecord],
) -> dict[str, Any]:
    cache = PseudoLabelCache(args.out, dataset=args.kind)
    write = {"depth": cache.write_depth, "semantics": cache.write_semantics}[product]
    stats = run_resumable(
        cache,
        [spec],
        images,
        lambda r: cache.has(product, r.rel),
        lambda r: write(r.rel, compute(r)),
        overwrite=args.overwrite,
        desc=f"{product} {spec.provider}",
        progress=not args.no_progress,
        shard=Shard.parse(args.shard) if args.shard else None,
    )
    return {"command": product, "provider": spec.provider, **stats.as_dict()}


def _select(args: argparse.Namespace, limit: bool = True) -> DatasetImages:
    """The run's images (the first ``--limit`` of them unless ``limit`` is false)."""
    count = args.limit if limit else None
    if args.target is None:  # the explicit nuScenes form
        selection = select_images(args.dataroot, args.version, args.split, args.scenes, count)
        return DatasetImages.from_selection(selection)
    return args.target.images(count)


def _nuscenes_only(args: argparse.Namespace, what: str) -> None:
    if args.kind != "nuscenes":
        raise PrepError(f"{what} is nuScenes-only; this dataset is {args.kind}")


def cmd_depth(args: argparse.Namespace) -> dict[str, Any]:
    if args.provider == "lidar":
        from queryocc_pl.pseudolabels.lidar_depth import LIDAR_DEPTH_VERSION, LidarDepthProvider

        if args.sweeps < 0:
            raise PrepError(f"--sweeps must be >= 0, got {args.sweeps}")
        if args.sweeps and args.kind != "nuscenes":
            raise PrepError(f"--sweeps is nuScenes-only; {args.kind} projects the keyframe's sweep")
        sel = _select(args)
        provider: Any
        if args.kind == "nuscenes":
            provider = LidarDepthProvider(
                sel.nusc, sel.dataroot, args.sweeps, args.scale, args.min_range_m
            )
        else:
            from queryocc_pl.pseudolabels.keyframe_lidar_depth import KeyframeLidarDepthProvider

            provider = KeyframeLidarDepthProvider(sel.dataroot, args.scale, args.min_range_m)
        spec = ProductSpec("depth", "lidar", LIDAR_DEPTH_VERSION, provider.parameters)
    else:
        from queryocc_pl.pseudolabels.metric3d import (
            METRIC3D_VERSION,
            Metric3DDepthProvider,
            load_metric3d,
        )

        model = load_metric3d(args.model, args.weights, args.repo, _device(args.device))
        sel = _select(args)
        provider = Metric3DDepthProvider(
            model, args.model, sel.dataroot, args.scale, _device(args.device)
        )
        spec = ProductSpec("depth", "metric3d", METRIC3D_VERSION, provider.parameters)
    return _run_images(args, "depth", spec, provider, sel.images)


def cmd_semantics(args: argparse.Namespace) -> dict[str, Any]:
    if args.provider == "lidarseg":
        from queryocc_pl.pseudolabels.lidarseg import LIDARSEG_VERSION, LidarsegSemanticsProvider

        _nuscenes_only(args, "--provider lidarseg (nuScenes-lidarseg labels)")
        sel = _select(args)
        provider: Any = LidarsegSemanticsProvider(
            sel.nusc, sel.dataroot, args.scale, args.min_range_m
        )
        spec = ProductSpec("semantics", "lidarseg", LIDARSEG_VERSION, provider.parameters)
    elif args.provider == "grounded_sam2":
        from queryocc_pl.pseudolabels.grounded_sam2 import (
            GROUNDED_SAM2_VERSION,
            GroundedSam2Provider,
            check_grounded_sam2,
        )

        # Check packages and files before the (slow) devkit load.
        check_grounded_sam2(
            args.grounding_dino_config,
            args.grounding_dino_weights,
            args.sam2_checkpoint,
            args.sam2_config,
        )
        sel = _select(args)
        refuse_distorted(sel.images, "grounded_sam2")
        provider = GroundedSam2Provider(
            args.grounding_dino_config,
            args.grounding_dino_weights,
            args.sam2_checkpoint,
            sel.dataroot,
            sam2_config=args.sam2_config,
            sam2_overrides=args.sam2_override,
            scale=args.scale,
            device=_device(args.device),
        )
        spec = ProductSpec("semantics", "grounded_sam2", GROUNDED_SAM2_VERSION, provider.parameters)
    else:
        from queryocc_pl.pseudolabels.grounded_sam import (
            GROUNDED_SAM_VERSION,
            GroundedSamProvider,
            check_grounded_sam,
        )

        # Check packages and files before the (slow) devkit load.
        check_grounded_sam(
            args.grounding_dino_config, args.grounding_dino_weights, args.sam_weights
        )
        sel = _select(args)
        refuse_distorted(sel.images, "grounded_sam")
        provider = GroundedSamProvider(
            args.grounding_dino_config,
            args.grounding_dino_weights,
            args.sam_weights,
            sel.dataroot,
            sam_type=args.sam_type,
            scale=args.scale,
            device=_device(args.device),
        )
        spec = ProductSpec("semantics", "grounded_sam", GROUNDED_SAM_VERSION, provider.parameters)
    return _run_images(args, "semantics", spec, provider, sel.images)


def cmd_vfm(args: argparse.Namespace) -> dict[str, Any]:
    shard = Shard.parse(args.shard) if args.shard else None
    from queryocc_pl.pseudolabels.dinov3 import Dinov3FeatureProvider, load_dinov3, prepare_vfm

    try:
        model_kwargs = json.loads(args.model_kwargs)
    except json.JSONDecodeError as err:
        raise PrepError(f"--model-kwargs is not valid JSON: {err}") from err
    if not isinstance(model_kwargs, dict):
        raise PrepError(f"--model-kwargs must be a JSON object, got {args.model_kwargs!r}")
    if args.dim < 1:
        raise PrepError(f"--dim must be >= 1, got {args.dim}")
    model = load_dinov3(args.model, args.weights, model_kwargs, _device(args.device))
    sel = _select(args)
    provider = Dinov3FeatureProvider(
        model, sel.dataroot, tuple(args.input_size), _device(args.device)
    )
    stats = prepare_vfm(
        PseudoLabelCache(args.out, dataset=args.kind),
        sel.images,
        provider,
        args.model,
        dim=args.dim,
        pca_samples=args.pca_samples,
        patches_per_image=args.patches_per_image,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        shard=shard,
    )
    return {"command": "vfm", "provider": "dinov3", **stats.as_dict()}


def cmd_import(args: argparse.Namespace) -> dict[str, Any]:
    if args.shard:
        raise PrepError("--shard is supported by depth and semantics, not by import")
    from queryocc_pl.pseudolabels.gaussianflowocc import import_gaussianflowocc

    _nuscenes_only(args, "import gaussianflowocc (their caches are of nuScenes)")
    if args.limit is not None and args.limit < 1:
        raise PrepError(f"--limit must be >= 1, got {args.limit}")
    sel = _select(args, limit=False)
    assert sel.nuscenes_index is not None  # nuScenes: listed through the devkit
    keyframes = sel.nuscenes_index.keyframes
    keyframes = keyframes[: args.limit] if args.limit else keyframes
    result = import_gaussianflowocc(
        PseudoLabelCache(args.out, dataset=args.kind),
        keyframes,
        args.depth_dir,
        args.semantics_dir,
        scale=args.scale,
        skip_missing=args.skip_missing,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    return {"command": "import", "source": args.source, **result}


def cmd_convert(args: argparse.Namespace) -> dict[str, Any]:
    from queryocc_pl.pseudolabels.convert import convert_cache

    result = convert_cache(
        args.cache,
        keep_raster=args.keep_raster,
        workers=args.workers,
        progress=not args.no_progress,
    )
    return {"command": "convert", "cache": str(args.cache), **result}


def cmd_frequencies(args: argparse.Namespace) -> dict[str, Any]:
    from queryocc_pl.pseudolabels.frequencies import cache_frequencies

    result = cache_frequencies(args.cache, args.source)
    if args.json_out:
        atomic_write_text(Path(args.json_out), json.dumps(result, indent=2, sort_keys=True))
    return {"command": "frequencies", **result}


def _check_cache_dataset(out: Path, kind: str) -> None:
    """Refuse, before any work, a cache folder whose manifest records another dataset kind."""
    try:
        PseudoLabelCache(out, dataset=kind).manifest()
    except QueryOccInputError as err:
        raise PrepError(
            f"--out {out} holds the pseudo-labels of another dataset ({err}); give this "
            f"{kind} dataset its own cache folder"
        ) from err


COMMANDS: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "depth": cmd_depth,
    "semantics": cmd_semantics,
    "vfm": cmd_vfm,
    "import": cmd_import,
    "convert": cmd_convert,
    "frequencies": cmd_frequencies,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``queryocc-prep``; returns 0, or 2 with a one-line error on stderr."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    configure_console_logging(args, argv)
    try:
        if args.command in LABELLING:
            # the dataset and its cache folder (a default --out) before anything is loaded
            args.target = prep_dataset.resolve_target(args)
            args.kind = args.target.kind if args.target is not None else DATASET_NAME
        # Before any model is loaded or image read: a read-only --out used to fail at the end.
        written = "cache" if args.command == "convert" else "out"
        folder = getattr(args, written, None)
        problem = folder_write_problem(Path(folder)) if folder else None
        if problem is not None:
            raise PrepError(f"--{written} {folder}: {problem}")
        if args.command in LABELLING:
            _check_cache_dataset(Path(args.out), args.kind)
        result = COMMANDS[args.command](args)
    # QueryOccInputError: a dataset file or record the listing found wrong (named there);
    # OSError: e.g. the disk fills up mid-run
    except (PrepError, QueryOccInputError, OSError) as err:
        print(f"queryocc-prep: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
