"""``queryocc-export``: the trained network as ONNX, its parity with PyTorch, and a torch-free run.

* ``queryocc-export [export] --config C --ckpt K --out DIR [--dtype float32|float16]
  [--batch N|dynamic] [--cameras N|dynamic] [--opset 18]``: the encoder, decoder and voxel-grid
  graphs and ``deploy.json`` (:mod:`queryocc_pl.deploy.export`);
* ``queryocc-export check --model DIR --config C [--ckpt K] [--samples N] [--out FILE]``: the
  graphs in onnxruntime beside PyTorch on the config's validation set, as JSON
  (:mod:`queryocc_pl.deploy.parity`); exit 1 when the issue's thresholds are missed (fp32);
* ``queryocc-export run --model DIR --dataroot R --nuscenes-version V (--split S | --scenes A,B)
  --out P``:
  ``<token>.npz`` predictions and ``predict_report.json`` as ``queryocc-cli predict`` writes them,
  with onnxruntime and NumPy only (:mod:`queryocc_pl.deploy.runtime`): this path imports no torch.

Exit status: 0 on success, 2 with one line on stderr for an input error (a missing file, a bad
argument, a graph that does not export: the message names it), 1 when ``check`` fails its
thresholds. This module imports torch only inside ``export`` and ``check``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Final

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.errors import (
    CheckpointError,
    ConfigError,
    InputFileMissingError,
    QueryOccInputError,
)

PROG: Final[str] = "queryocc-export"
SUBCOMMANDS: Final[tuple[str, ...]] = ("export", "check", "run")
INPUT_ERROR_STATUS: Final[int] = 2


def _size(text: str) -> int | None:
    """``dynamic`` -> None, else a positive int."""
    if text.strip().lower() == "dynamic":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'dynamic', got {text!r}")
    return value


def _parser(command: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"{PROG} {command}" if command != "export" else PROG,
        description=__doc__.splitlines()[0],
    )
    add_common_arguments(parser)
    if command == "export":
        parser.add_argument("--config", action="append", required=True, help="config file(s)")
        parser.add_argument("--ckpt", required=True, help="the trained checkpoint")
        parser.add_argument("--out", required=True, help="the export folder")
        parser.add_argument("--dtype", choices=("float32", "float16"), default="float32")
        parser.add_argument("--batch", type=_size, default=None, help="N or dynamic (default)")
        parser.add_argument("--cameras", type=_size, default=6, help="N (default 6) or dynamic")
        parser.add_argument("--opset", type=int, default=18)
        parser.add_argument(
            "--voxel-chunk-size", type=int, default=None, help="voxel queries per decoder pass"
        )
    elif command == "check":
        parser.add_argument("--model", required=True, help="the export folder")
        parser.add_argument("--config", action="append", required=True, help="config file(s)")
        parser.add_argument("--ckpt", default=None, help="default: the sidecar's checkpoint")
        parser.add_argument("--samples", type=int, default=None, help="validation samples")
        parser.add_argument("--out", default=None, help="also write the JSON here")
        parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads")
    else:
        parser.add_argument("--model", required=True, help="the export folder")
        parser.add_argument("--dataroot", required=True, help="nuScenes-format dataroot")
        parser.add_argument(
            "--nuscenes-version", default="v1.0-trainval", help="the tables folder's name"
        )
        where = parser.add_mutually_exclusive_group(required=True)
        where.add_argument("--split", help="a split of <dataroot>/splits.json or nuScenes'")
        where.add_argument("--scenes", help="comma-separated scene names")
        parser.add_argument("--out", required=True, help="the prediction folder")
        parser.add_argument("--max-samples", type=int, default=None)
        parser.add_argument("--batch-size", type=int, default=1)
        parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads")
        parser.add_argument("--providers", default=None, help="comma-separated ORT providers")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console script ``queryocc-export`` (module docstring); returns the exit status."""
    given = argv
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in SUBCOMMANDS else "export"
    if argv and argv[0] in SUBCOMMANDS:
        argv = argv[1:]
    args = _parser(command).parse_args(argv)
    configure_console_logging(args, given)
    prog = PROG if command == "export" else f"{PROG} {command}"
    try:
        if command == "run":
            return _run(args)
        if command == "check":
            return _check(args)
        return _export(args)
    except QueryOccInputError as err:
        print(f"{prog}: error: {err}", file=sys.stderr, flush=True)
        return INPUT_ERROR_STATUS


def _need_file(flag: str, path: str) -> Path:
    if not Path(path).is_file():
        raise InputFileMissingError(f"{flag} {path}: file not found")
    return Path(path)


def _load(configs: list[str], ckpt: Path) -> tuple[Any, Any]:
    """The config's datamodule and the module with the checkpoint's weights (eval mode)."""
    from queryocc_pl.cli.viz_inputs import VizInputError, load_config_objects

    for path in configs:
        _need_file("--config", path)
    try:
        datamodule, module = load_config_objects(configs, [], str(ckpt), "cpu")
    except VizInputError as err:
        raise CheckpointError(str(err)) from err
    return datamodule, module


def _export(args: argparse.Namespace) -> int:
    from queryocc_pl.deploy.export import export_model

    ckpt = _need_file("--ckpt", args.ckpt)
    datamodule, module = _load(args.config, ckpt)
    image_hw = getattr(datamodule, "image_size", None)
    if image_hw is None:
        raise ConfigError(f"--config {args.config}: the data block has no image_size")
    sidecar = export_model(
        module,
        Path(args.out),
        image_hw=(int(image_hw[0]), int(image_hw[1])),
        batch=args.batch,
        num_cameras=args.cameras,
        dtype=args.dtype,
        opset=args.opset,
        voxel_chunk_size=args.voxel_chunk_size,
        checkpoint=ckpt,
        config_files=args.config,
    )
    print(
        json.dumps(
            {
                "out": str(args.out),
                "files": [g.file for g in sidecar.graphs.values()] + ["deploy.json"],
                "dtype": sidecar.dtype,
                "image_hw": [sidecar.image["height_px"], sidecar.image["width_px"]],
            },
            indent=2,
        )
    )
    return 0


def _check(args: argparse.Namespace) -> int:
    from queryocc_pl.deploy.export import file_sha256
    from queryocc_pl.deploy.parity import check_parity
    from queryocc_pl.deploy.runtime import DeployedModel

    model = DeployedModel(Path(args.model), threads=args.threads)
    recorded = model.sidecar.checkpoint
    ckpt = args.ckpt or recorded.get("path")
    if not ckpt:
        raise CheckpointError(f"--model {args.model}: the sidecar names no checkpoint; pass --ckpt")
    ckpt_path = _need_file("--ckpt", ckpt)
    if recorded.get("sha256") and file_sha256(ckpt_path) != recorded["sha256"]:
        raise CheckpointError(
            f"--ckpt {ckpt_path}: not the checkpoint the export was made from (sha256 differs "
            f"from deploy.json's {recorded['sha256'][:12]}...)"
        )
    datamodule, module = _load(args.config, ckpt_path)
    dataset = datamodule.build_dataset("val")
    deterministic = _trainer_deterministic(args.config)
    if deterministic:
        # PyTorch as the config runs it (Lightning's trainer.deterministic): the splat's
        # index_add otherwise sums in a thread-dependent order, and PyTorch differs from itself
        import torch

        torch.use_deterministic_algorithms(True)
    report = check_parity(module, model, dataset, args.samples)
    report["torch_deterministic"] = deterministic
    text = json.dumps(report, indent=2, sort_keys=True)
    if args.out:
        atomic_write_text(args.out, text + "\n")
    print(text)
    return 0 if report["passed"] in (True, None) else 1


def _trainer_deterministic(configs: list[str]) -> bool:
    """``trainer.deterministic`` of the config files (the last one that sets it)."""
    import yaml

    value = False
    for path in configs:
        document = yaml.safe_load(Path(path).read_text()) or {}
        trainer = document.get("trainer") if isinstance(document, dict) else None
        if isinstance(trainer, dict) and "deterministic" in trainer:
            value = trainer["deterministic"] is True
    return value


def _run(args: argparse.Namespace) -> int:
    from queryocc_pl.deploy.runtime import DeployedModel, predict_folder
    from queryocc_pl.formats.nuscenes_splits import split_scenes

    providers = args.providers.split(",") if args.providers else None
    model = DeployedModel(
        Path(args.model), providers=providers, threads=args.threads, roles=("encoder", "voxels")
    )
    dataroot = Path(args.dataroot)
    if args.scenes:
        scenes = [s for s in args.scenes.split(",") if s]
    else:
        scenes = split_scenes(dataroot, args.split)
    if args.batch_size < 1:
        raise ConfigError(f"--batch-size {args.batch_size}: expected a positive integer")
    report = predict_folder(
        model,
        dataroot,
        args.nuscenes_version,
        scenes,
        Path(args.out),
        max_samples=args.max_samples,
        batch_size=args.batch_size,
    )
    summary = {key: report[key] for key in ("num_samples", "bad_samples")}
    print(json.dumps({"out": str(args.out), "providers": model.providers, **summary}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
