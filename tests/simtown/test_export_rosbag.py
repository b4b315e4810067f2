"""``queryocc-sim --format rosbag2|rosbag1``: one bag per scene beside the split file, written
once (a rerun with the same parameters leaves it), that ``queryocc-import rosbag`` reads back
into the rig log of the same scene."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.data.rig_log_files import read_poses_csv, read_rig_yaml
from queryocc_pl.data.rosbag_import import BagImport, camera_topics, import_rosbag
from simtown import cli
from simtown.config import SimConfig
from simtown.export_rig import export_rig
from simtown.export_rosbag import (
    FORMATS,
    LIDAR_TOPIC,
    ODOMETRY_TOPIC,
    STORAGES,
    export_rosbag,
    image_topic,
)

ARGS = ["--scenes", "1", "--frames", "2", "--val-scenes", "0", "--image-size", "160", "90"]
ARGS += ["--lidar-azimuth-steps", "128", "--seed", "5", "--distort"]


def test_the_cli_choices_are_the_exporter_s() -> None:
    assert set(cli.ROSBAG_FORMATS) == set(FORMATS)
    assert set(cli.ROSBAG_STORAGES) == set(STORAGES)


@pytest.mark.parametrize(("fmt", "storage"), [("rosbag2", "mcap"), ("rosbag1", "sqlite3")])
def test_queryocc_sim_writes_bags_that_import_as_the_rig_log(
    fmt: str, storage: str, tmp_path: Path
) -> None:
    out = tmp_path / "bags"
    argv = ["--format", fmt, "--rosbag-storage", storage, "--out", str(out), *ARGS]
    assert cli.main(argv) == 0
    bag = out / ("scene-0000.bag" if fmt == "rosbag1" else "scene-0000")
    if fmt == "rosbag2":
        assert (bag / "metadata.yaml").is_file()
        assert len(list(bag.glob("*.mcap"))) == 1
    assert bag.exists()
    assert json.loads((out / "splits.json").read_text()) == {"train": ["scene-0000"], "val": []}
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [bag.name, "splits.json", "SIMTOWN.json"]
    )
    stamp = (out / "SIMTOWN.json").stat().st_mtime_ns
    with pytest.raises(ValueError, match=r"SIMTOWN.json: the export there was made with"):
        export_rosbag(SimConfig(scenes=1, val_scenes=0), out, fmt)  # other parameters: refused
    assert cli.main(argv) == 0  # the same parameters: left as is
    assert (out / "SIMTOWN.json").stat().st_mtime_ns == stamp

    config = SimConfig(scenes=1, frames=2, val_scenes=0, image_width=160, image_height=90,
                       lidar_azimuth_steps=128, seed=5)  # fmt: skip
    rig = export_rig(config, tmp_path / "rig", distorted=True) / "logs" / "scene-0000"
    names = read_rig_yaml(rig / "rig.yaml").camera_names()
    spec = BagImport(
        bag=bag,
        root=tmp_path / "imported",
        log_id="scene-0000",
        cameras=camera_topics([f"{image_topic(n)}={n}" for n in names], None),
        odometry=ODOMETRY_TOPIC,
        lidar=LIDAR_TOPIC,
    )
    summary = import_rosbag(spec, progress=False)
    assert (summary["images_written"], summary["sweeps_written"]) == (2 * 6, 3)
    log = tmp_path / "imported" / "logs" / "scene-0000"
    for image in rig.rglob("*.jpg"):
        assert (log / image.relative_to(rig)).read_bytes() == image.read_bytes()
    (ta, pa), (tb, pb) = read_poses_csv(rig / "poses.csv"), read_poses_csv(log / "poses.csv")
    np.testing.assert_array_equal(tb, ta)
    np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-9)
