"""The dataset from its scene fragments: each scene's table rows, merged into the tables.

A scene's rows are written last and atomically as ``DIR/.simtown/scenes/<name>.json`` (its
fragment), so a rerun skips scenes whose fragment exists (:func:`load_fragment`);
:func:`finalize` merges the fragments into the 13 tables, ``splits.json``, ``SIMTOWN.json``
and the pseudo-label manifest.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from queryocc_pl.pseudolabels import PseudoLabelCache
from simtown import nuscenes_writer as nw
from simtown.config import DATASET_NAME, GENERATOR_VERSION, VERSION, SimConfig, scene_name


def fragment_path(root: Path, index: int) -> Path:
    return root / ".simtown" / "scenes" / f"{scene_name(index)}.json"


def load_fragment(
    root: Path, index: int, config: SimConfig
) -> dict[str, list[dict[str, Any]]] | None:
    """The finished scene's rows, or None when it must be (re)generated.

    A fragment made with different parameters raises: mixing two configurations in one folder
    would silently corrupt the dataset.
    """
    path = fragment_path(root, index)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(
            f"{path}: corrupt scene fragment ({err}); delete it to regenerate"
        ) from err
    if data.get("config") != config.as_dict():
        raise ValueError(
            f"{path}: made with parameters {data.get('config')}, not {config.as_dict()}; "
            "use another --out folder or delete the old dataset"
        )
    return data["tables"]


def finalize(
    root: Path, config: SimConfig, fragments: list[dict[str, list[dict[str, Any]]]]
) -> None:
    """Write the 13 tables, splits, ``SIMTOWN.json`` and the pseudo-label manifest."""
    tables = nw.static_tables(config.rig(), config.seed)
    for name in nw.SCENE_TABLES:
        tables[name] = [row for frag in fragments for row in frag[name]]
    for name in nw.TABLE_NAMES:
        nw.write_json(root / VERSION / f"{name}.json", tables[name])
    names = [scene_name(i) for i in range(config.scenes)]
    n_train = config.scenes - config.val_scenes
    nw.write_json(root / "splits.json", {"train": names[:n_train], "val": names[n_train:]})
    cache = PseudoLabelCache(root / "pseudolabels", DATASET_NAME)
    count = config.scenes * config.frames * len(config.rig().cameras)
    label_rig = config.label_rig()
    parameters = {
        "generator_version": GENERATOR_VERSION,
        "seed": config.seed,
        "depth_noise_inv_m": config.depth_noise,
        "label_flip": config.label_flip,
        "size_px": [label_rig.cameras[0].width_px, label_rig.cameras[0].height_px],
    }
    cache.record("depth", "simtown-renderer (z-depth, m)", parameters, count)
    cache.record("semantics", "simtown-renderer (trained ids, 255 = sky)", parameters, count)
    nw.write_json(
        root / "SIMTOWN.json", {**config.as_dict(), "version": VERSION, "dataset": DATASET_NAME}
    )
