"""Config checks that need no model or data: the ``--config`` files before jsonargparse reads
them, and the image size against the encoder's and the depth targets' strides before anything is
built. Each raises :class:`~queryocc_pl.errors.ConfigError` naming the file or the keys.

* a YAML error names the file, line and column (jsonargparse names neither);
* an overlay (``configs/ablations/*.yaml``, ``configs/queryocc_extended.yaml``) given first, with
  no full config before it: its header's ``run:`` line names the base, the message says to give
  it first (jsonargparse reported an option "not accepted");
* an image size that the encoder's stride does not divide, or ``supervision.depth_stride`` other
  than ``encoder.feature_stride`` (found at the first batch before, after the model was built);
* a ``supervision`` block whose settings conflict (the lidar source with rendering rays), naming
  the file that set each key (:mod:`~queryocc_pl.cli.config_sources`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from queryocc_pl.cli.config_sources import config_files, key_sources
from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry.strides import check_feature_stride


def overlay_bases(path: Path, text: str) -> list[str]:
    """The configs an overlay's header names before it (``# run: queryocc-cli fit --config
    BASE --config <this file>``); empty for a full config."""
    header = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        header.append(line)
    named = re.findall(r"--config[= ](\S+)", "\n".join(header))
    mine = [i for i, name in enumerate(named) if Path(name).name == path.name]
    return named[: mine[0]] if mine else []


def check_config_files(args: list[str]) -> None:
    """Raise :class:`ConfigError` for a ``--config`` file that is not valid YAML (naming the file,
    line and problem) or for an overlay given first, without a base config before it."""
    files = config_files(args)
    for position, path in enumerate(files):
        text = path.read_text()
        try:
            yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            problem = getattr(err, "problem", None) or str(err).splitlines()[0]
            raise ConfigError(f"--config {path}: not valid YAML:{where}: {problem}") from None
        bases = overlay_bases(path, text)
        if position == 0 and bases:
            configs = " ".join(f"--config {name}" for name in [*bases, str(path)])
            raise ConfigError(
                f"--config {path} is an overlay: give {' and '.join(bases)} first "
                f"(queryocc-cli fit {configs})"
            )


def _get(node: Any, *keys: str) -> Any:
    """``node[k0][k1]...`` over Namespaces, dicts and dataclasses; None where a key is missing."""
    for key in keys:
        if node is None:
            return None
        node = node.get(key) if hasattr(node, "get") else getattr(node, key, None)
    return node


def _data_blocks(data: Any) -> list[tuple[str, Any]]:
    """``(key, init_args)`` of the datamodule block and, for a mixture, of each child."""
    children = _get(data, "init_args", "datasets")
    blocks = [("data.init_args", _get(data, "init_args"))]
    if isinstance(children, list):
        blocks += [
            (f"data.init_args.datasets[{i}].init_args", _get(child, "init_args"))
            for i, child in enumerate(children)
        ]
    return blocks


def check_supervision(data: Any, args: list[str]) -> None:
    """Raise :class:`ConfigError` for a ``supervision`` block (each dataset's, for a mixture)
    whose settings :class:`~queryocc_pl.supervision.config.SupervisionConfig` refuses, before
    anything is built, naming the config file (or the command line) that set each key at fault.
    A block given as a built config, or none, is not checked here."""
    from queryocc_pl.supervision.config import SupervisionConfig

    for where, block in _data_blocks(data):
        given = _get(block, "supervision")
        values = given.as_dict() if hasattr(given, "as_dict") else given
        if not isinstance(values, dict):
            continue
        try:
            SupervisionConfig(**values)
        except ConfigError as err:
            sources = key_sources(f"{where}.supervision", err.keys, args)
            raise ConfigError(f"{err}{sources}", keys=err.keys) from None
        except TypeError:
            continue  # a key SupervisionConfig does not take: jsonargparse reports it


def check_strides(model: Any, data: Any) -> None:
    """Raise :class:`ConfigError` when ``data``'s ``image_size`` (each dataset's, for a
    mixture) is not divisible by the encoder's stride, or its ``supervision.depth_stride``
    differs from ``model``'s ``network.encoder.feature_stride``
    (:func:`~queryocc_pl.geometry.strides.check_feature_stride` on each datamodule block). Values
    that are not set (another model or datamodule class) are not checked."""
    feature_stride = _get(model, "init_args", "network", "encoder", "feature_stride")
    if not isinstance(feature_stride, int):
        return
    feature_key = "model.init_args.network.encoder.feature_stride"
    for where, block in _data_blocks(data):
        size = _get(block, "image_size")
        sized = isinstance(size, (list, tuple)) and all(isinstance(v, int) for v in size)
        depth_stride = _get(block, "supervision", "depth_stride")
        check_feature_stride(
            feature_stride,
            size if sized and len(size) == 2 else None,
            depth_stride if isinstance(depth_stride, int) else None,
            feature_key,
            where,
        )
