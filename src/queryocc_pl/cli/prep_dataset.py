"""Which dataset a ``queryocc-prep`` command labels, and where its cache goes.

Two forms:

- **from a training config**: ``--config FILE [--config OVERLAY ...]``, the files ``queryocc-cli
  fit`` takes. Their ``data`` blocks are merged in order and the datamodule is built from
  ``class_path`` / ``init_args`` by jsonargparse, as LightningCLI does (no model, no trainer, no
  ``prepare_data``). A ``MixedDataModule`` needs ``--dataset NAME_OR_INDEX`` (a child's
  ``dataset_name`` or position); ``--stage`` chooses stages (default all three).
- **explicit**: ``--dataset-kind nuscenes|av2|nuplan|rig --dataroot ROOT``. nuScenes takes
  ``--version`` and ``--split`` (a devkit split) or ``--scenes``; AV2 ``--split`` (a split folder,
  default every one of ``train``, ``val``, ``test`` there) and nuPlan ``--split`` (a database
  folder below the root, default every folder of ``splits/``), both with ``--logs`` (the
  datamodules' log allow-list: ids/names or a text/YAML file) and ``--keyframe-hz``. Rig logs
  take ``--split`` (a stage of ``splits.json``: ``train``, ``val`` or ``test``, default every one
  it lists; no ``splits.json``: every log) or ``--logs``, and ``--keyframe-hz``; the other
  keyframe rules (``reference``, ``sync_tolerance_s``) are the datamodule's defaults, so a root
  whose training config sets them is labelled from that config.

``--out`` defaults to the cache the datamodule reads without a setting (its ``pseudolabel_root``,
else ``<dataset root>/pseudolabels``), so a ``fit`` of the same config finds the cache.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from queryocc_pl.data.av2_datamodule import AV2DataModule
from queryocc_pl.data.av2_index import AV2_SPLITS
from queryocc_pl.data.base_datamodule import QueryOccDataModule
from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule
from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.nuplan_datamodule import NuPlanDataModule
from queryocc_pl.data.rig_log_datamodule import RigLogDataModule
from queryocc_pl.pseudolabels.dataset_images import (
    DEFAULT_CACHE_FOLDER,
    STAGES,
    DatasetImages,
    datamodule_images,
    datamodule_kind,
    default_cache,
)
from queryocc_pl.pseudolabels.images import DATASET_KINDS, ImageRecord, PrepError


@dataclass
class PrepTarget:
    """The dataset of one run: its kind, the cache folder and how its images are listed.

    Attributes:
        kind: ``nuscenes``, ``av2``, ``nuplan`` or ``rig``.
        out: the cache folder (``--out`` or the datamodule's default).
        parts: ``(datamodule, stages)`` whose images are listed (several for an explicit AV2 or
            nuPlan root with more than one split); empty for the explicit nuScenes form.
        skip_missing: leave out stages whose split folder is absent (no ``--stage`` given).
    """

    kind: str
    out: Path
    parts: list[tuple[KeyframeDataModule, tuple[str, ...]]]
    skip_missing: bool = False

    def images(self, limit: int | None = None) -> DatasetImages:
        """The images of every part, each once, the first ``limit`` of them."""
        if limit is not None and limit < 1:
            raise PrepError(f"--limit must be >= 1, got {limit}")
        listed = [
            datamodule_images(dm, stages, skip_missing=self.skip_missing)
            for dm, stages in self.parts
        ]
        records: dict[str, ImageRecord] = {}
        for part in listed:
            for record in part.images:
                records.setdefault(record.rel, record)
        images = list(records.values())
        return dataclasses.replace(listed[0], images=images[:limit] if limit else images)


def add_arguments(group: argparse._ArgumentGroup) -> None:
    """The dataset options beside the nuScenes ones (``--dataroot --version --split --scenes``)."""
    group.add_argument(
        "--config",
        action="append",
        metavar="FILE",
        help="a training config (repeatable: later files overlay earlier ones); its data block "
        "is the dataset",
    )
    group.add_argument(
        "--dataset",
        metavar="NAME_OR_INDEX",
        help="with --config of a MixedDataModule: the child's dataset_name or position",
    )
    group.add_argument(
        "--stage",
        nargs="+",
        choices=[*STAGES, "all"],
        help="with --config: the datamodule's stages whose images are labelled (default all)",
    )
    group.add_argument(
        "--dataset-kind",
        choices=DATASET_KINDS,
        help="with --dataroot: the dataset's format (default nuscenes)",
    )
    group.add_argument(
        "--logs",
        nargs="+",
        metavar="LOG",
        help="av2/nuplan/rig: log allow-list, ids or names, or one text/YAML file of them",
    )
    group.add_argument(
        "--keyframe-hz",
        type=float,
        default=2.0,
        help="av2/nuplan/rig: keyframe rate (as the datamodule)",
    )
    group.add_argument(
        "--sensor-dir", default="sensor_blobs", help="nuplan: sensor folder below the root"
    )


def resolve_target(args: argparse.Namespace) -> PrepTarget | None:
    """The run's dataset and cache folder (sets ``args.out`` when it was not given); None for
    the explicit nuScenes form, which the devkit path lists (``--out`` then defaults to
    ``<dataroot>/pseudolabels``).

    Raises:
        PrepError: neither or both forms, options of the other form, or an unknown child.
    """
    explicit = args.dataroot is not None
    if args.config and explicit:
        raise PrepError("give either --config (a training config) or --dataroot, not both")
    if not args.config and not explicit:
        raise PrepError("give the dataset: --config FILE, or --dataroot ROOT [--dataset-kind ...]")
    if args.config:
        for flag, value in (("--dataset-kind", args.dataset_kind), ("--logs", args.logs)):
            if value is not None:
                raise PrepError(
                    f"{flag} goes with --dataroot; with --config the data block says it"
                )
        if args.split is not None or args.scenes:
            raise PrepError("--split/--scenes go with --dataroot; with --config use --stage")
        datamodule = choose_dataset(load_datamodule(args.config), args.dataset)
        stages = STAGES if not args.stage or "all" in args.stage else tuple(args.stage)
        target = PrepTarget(
            datamodule_kind(datamodule),
            default_cache(datamodule),
            [(datamodule, tuple(dict.fromkeys(stages)))],
            skip_missing=not args.stage,
        )
    else:
        for flag, value in (("--dataset", args.dataset), ("--stage", args.stage)):
            if value is not None:
                raise PrepError(f"{flag} goes with --config")
        kind = args.dataset_kind or "nuscenes"
        root = Path(args.dataroot)
        # a rig root without --split/--logs: every stage splits.json has
        every_stage = kind == "rig" and args.split is None and args.logs is None
        target = PrepTarget(
            kind,
            root / DEFAULT_CACHE_FOLDER,
            explicit_parts(kind, root, args),
            skip_missing=every_stage,
        )
    if args.out is None:
        args.out = str(target.out)
    return target if target.parts else None


def explicit_parts(
    kind: str, root: Path, args: argparse.Namespace
) -> list[tuple[KeyframeDataModule, tuple[str, ...]]]:
    """``(datamodule, ("train",))`` per split of an explicit AV2 / nuPlan root, one rig-log
    datamodule with its stages; none for nuScenes (listed through the devkit)."""
    if kind == "nuscenes":
        if args.logs is not None:
            raise PrepError("--logs is for av2 and nuplan; nuScenes takes --split or --scenes")
        return []
    if args.scenes:
        raise PrepError(f"--scenes is for nuScenes; {kind} takes --split and --logs")
    if not root.is_dir():
        raise PrepError(f"--dataroot {root}: no such folder")
    logs = args.logs[0] if args.logs is not None and len(args.logs) == 1 else args.logs
    common: dict[str, Any] = {"train_logs": logs, "keyframe_hz": args.keyframe_hz}
    if kind == "rig":
        return [rig_part(root, args.split, common)]
    if kind == "av2":
        splits = [args.split] if args.split else [s for s in AV2_SPLITS if (root / s).is_dir()]
        if not splits:
            raise PrepError(f"--dataroot {root}: no AV2 split folder ({', '.join(AV2_SPLITS)})")
        made: list[KeyframeDataModule] = [
            AV2DataModule(str(root), train_split=s, **common) for s in splits
        ]
    else:
        db_root = root / "splits"
        found = sorted(
            p.relative_to(root).as_posix()
            for p in (db_root.iterdir() if db_root.is_dir() else ())
            if p.is_dir()
        )
        splits = [args.split] if args.split else found
        if not splits:
            raise PrepError(f"--dataroot {root}: no nuPlan database folder in {root / 'splits'}")
        made = [
            NuPlanDataModule(str(root), train_db_dir=s, sensor_dir=args.sensor_dir, **common)
            for s in splits
        ]
    return [(dm, ("train",)) for dm in made]


def rig_part(
    root: Path, split: str | None, common: dict[str, Any]
) -> tuple[KeyframeDataModule, tuple[str, ...]]:
    """The rig-log datamodule of an explicit root and the stages to list: ``--logs`` as its
    training logs, else ``--split`` (one stage of ``splits.json``), else every stage (those
    ``splits.json`` leaves out or empty are skipped, :func:`datamodule_images`).

    Raises:
        PrepError: ``--split`` not a stage, or given with ``--logs``.
    """
    if split is not None and split not in STAGES:
        raise PrepError(f"--split {split!r}: a rig-log split is one of {list(STAGES)}")
    if split is not None and common["train_logs"] is not None:
        raise PrepError("rig logs: give either --split (of splits.json) or --logs, not both")
    stages = ("train",) if common["train_logs"] is not None else (split,) if split else STAGES
    return RigLogDataModule(str(root), **common), stages


def load_datamodule(configs: list[str]) -> QueryOccDataModule:
    """The datamodule of the configs' merged ``data`` blocks, built as LightningCLI builds it.

    Raises:
        PrepError: a missing file, no ``data`` block, or a block jsonargparse refuses.
    """
    from jsonargparse import ArgumentParser

    blocks = [data_block(Path(c)) for c in configs]
    blocks = [b for b in blocks if b is not None]
    if not blocks:
        raise PrepError(f"--config {' '.join(configs)}: no 'data' block in any of them")
    parser = ArgumentParser(exit_on_error=False)
    parser.add_subclass_arguments(QueryOccDataModule, "data", required=True)
    try:
        cfg = parser.parse_args([f"--data={yaml.safe_dump(b)}" for b in blocks])
        return parser.instantiate_classes(cfg).data
    except Exception as err:  # jsonargparse's and the datamodule's own checks: name the files
        raise PrepError(f"--config {' '.join(configs)}: data block: {err}") from err


def data_block(config: Path) -> dict[str, Any] | None:
    """The ``data`` block of a config file (a ``data: FILE`` reference read relative to it), or
    None when it has none."""
    if not config.is_file():
        raise PrepError(f"--config {config}: no such file")
    try:
        raw = yaml.safe_load(config.read_text()) or {}
        data = raw.get("data") if isinstance(raw, dict) else None
        if isinstance(data, str):
            data = yaml.safe_load((config.parent / data).read_text())
    except (OSError, yaml.YAMLError) as err:
        raise PrepError(f"--config {config}: cannot read its data block ({err})") from err
    if data is not None and not isinstance(data, dict):
        raise PrepError(f"--config {config}: 'data' must be a class_path/init_args block")
    return data


def choose_dataset(datamodule: QueryOccDataModule, selector: str | None) -> KeyframeDataModule:
    """The child of a mixture named by ``selector`` (``dataset_name`` or position), or the
    datamodule itself.

    Raises:
        PrepError: a mixture without ``selector``, or a selector no child matches (the
            children are listed).
    """
    children = (
        list(datamodule.datasets) if isinstance(datamodule, MixedDataModule) else [datamodule]
    )
    listing = ", ".join(
        f"{i}: {getattr(dm, 'dataset_name', '?')} ({type(dm).__name__})"
        for i, dm in enumerate(children)
    )
    if selector is None:
        if isinstance(datamodule, MixedDataModule):
            raise PrepError(
                f"the config's data block is a {type(datamodule).__name__}: choose one of its "
                f"datasets with --dataset NAME_OR_INDEX ({listing})"
            )
        chosen = datamodule
    else:
        matches = [
            dm
            for i, dm in enumerate(children)
            if selector in (str(i), getattr(dm, "dataset_name", None))
        ]
        if not matches:
            raise PrepError(f"--dataset {selector!r}: no such dataset in the config ({listing})")
        chosen = matches[0]
    if not isinstance(chosen, KeyframeDataModule):
        raise PrepError(f"{type(chosen).__name__} is not a keyframe datamodule ({listing})")
    return chosen
