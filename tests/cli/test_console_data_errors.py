"""Bad data on disk, through the installed ``queryocc-cli`` in a subprocess: each case exits 2
with one message naming the file (and the record), at most five lines of stderr besides the
run's log records, no traceback; a checkpoint that cannot be written (a full disk, a file size
limit) says which file and why.

Each case breaks one thing in a copy of the session simtown and runs one step of the shipped
demo config on it (slow: ``make test-all``; the same messages are asserted on the readers in
tests/data/test_input_errors.py and in-process in tests/cli/test_user_errors.py).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from shipped_runs import assert_input_error, demo_step_args, run_cli

pytestmark = pytest.mark.slow

VERSION = "v1.0-simtown"
#: a child whose file writes stop at this size: the run's logs fit, a demo checkpoint does not
FILE_SIZE_LIMIT_BYTES = 200_000


def _edit_table(root: Path, name: str, edit: Callable[[list[dict]], None]) -> Path:
    path = root / VERSION / f"{name}.json"
    records = json.loads(path.read_text())
    edit(records)
    path.write_text(json.dumps(records))
    return path


def _missing_image(root: Path) -> tuple[str, ...]:
    images = sorted((root / "samples").glob("CAM_*/*.jpg"))
    for image in images:
        image.unlink()
    return ("image file is missing: ", str(root / "samples"))


def _corrupt_image(root: Path) -> tuple[str, ...]:
    for image in sorted((root / "samples").glob("CAM_*/*.jpg")):
        image.write_bytes(b"not a jpeg")
    return ("image file cannot be decoded (corrupt or not an image): ", str(root / "samples"))


def _nan_ego_pose(root: Path) -> tuple[str, ...]:
    def edit(poses: list[dict]) -> None:
        for pose in poses:
            pose["translation"][0] = float("nan")

    path = _edit_table(root, "ego_pose", edit)
    return (f"in {path}): non-finite pose or calibration [nan, ",)


def _quaternion_of_norm_0_864(root: Path) -> tuple[str, ...]:
    """One rotation component zeroed, as by a bad edit (norm 0.864, was silently normalised)."""
    zeroed: dict[str, str] = {}

    def edit(records: list[dict]) -> None:
        record = records[0]
        record["rotation"] = [0.5, 0.5, 0.5, 0.0]  # norm 0.866
        zeroed["token"] = record["token"]

    path = _edit_table(root, "calibrated_sensor", edit)
    return (f"calibrated_sensor {zeroed['token']} in {path}", "expected a unit quaternion")


def _table_not_json(root: Path) -> tuple[str, ...]:
    path = root / VERSION / "calibrated_sensor.json"
    path.write_text(path.read_text()[:-40])  # cut short, as by a failed copy
    return (f"{path}: not valid JSON (",)


def _sample_token_missing(root: Path) -> tuple[str, ...]:
    path = _edit_table(root, "sample", lambda records: records.pop(0))
    return ("refers to sample_token ", f"which is not in {path}")


def _pseudo_label_of_the_wrong_shape(root: Path) -> tuple[str, ...]:
    entries = sorted((root / "pseudolabels" / "depth").rglob("*.npy"))
    for entry in entries:
        depth = np.load(entry)
        np.save(entry, depth[: depth.shape[0] // 2])
    return (str(root / "pseudolabels" / "depth"), "depth entry is ", "but its image is ")


DATA_CASES: dict[str, Callable[[Path], tuple[str, ...]]] = {
    "missing-image": _missing_image,
    "corrupt-image": _corrupt_image,
    "nan-ego-pose": _nan_ego_pose,
    "non-unit-quaternion": _quaternion_of_norm_0_864,
    "table-not-json": _table_not_json,
    "sample-token-missing": _sample_token_missing,
    "pseudo-label-shape": _pseudo_label_of_the_wrong_shape,
}


@pytest.mark.parametrize("case", list(DATA_CASES))
def test_bad_data_exits_2_naming_the_file(simtown_root: Path, tmp_path: Path, case: str) -> None:
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    expected = DATA_CASES[case](root)
    result = run_cli(demo_step_args("fit", root, tmp_path / "out"), timeout_s=300)
    assert_input_error(result, "queryocc-cli fit", *expected)


def test_labels_without_semantics_exit_2_naming_the_file(
    simtown_root: Path, tmp_path: Path
) -> None:
    root = tmp_path / "simtown"
    shutil.copytree(simtown_root, root)
    for labels in sorted((root / "gts").rglob("labels.npz")):
        with np.load(labels) as data:
            kept = {key: data[key] for key in data.files if key != "semantics"}
        np.savez(labels, **kept)
    result = run_cli(demo_step_args("test", root, tmp_path / "out"), timeout_s=300)
    assert_input_error(
        result, "queryocc-cli test", str(root / "gts"), "labels.npz: missing key 'semantics'"
    )


def test_a_file_size_limit_during_the_checkpoint_write_names_the_file(
    simtown_root: Path, tmp_path: Path
) -> None:
    """``ulimit -f`` (Python ignores SIGXFSZ: the write fails with EFBIG), instead of
    torch's ``[enforce fail at inline_container.cc] unexpected pos``."""
    out = tmp_path / "out"
    result = run_cli(
        demo_step_args("fit", simtown_root, out),
        timeout_s=300,
        file_size_limit_bytes=FILE_SIZE_LIMIT_BYTES,
    )
    line = assert_input_error(
        result,
        "queryocc-cli fit",
        "last.ckpt cannot be written: the file size limit of this process (ulimit -f: "
        f"{FILE_SIZE_LIMIT_BYTES} bytes) was reached",
        "(EFBIG)",
    )
    assert str(out) in line
    assert not list(out.rglob("*.ckpt"))  # no truncated checkpoint under the target's name


@pytest.fixture
def small_disk(tmp_path: Path) -> Path:
    """A 2 MiB tmpfs (a full disk for a demo checkpoint); skipped where mounting is not allowed
    (not root, or a container without CAP_SYS_ADMIN)."""
    mount_point = tmp_path / "small-disk"
    mount_point.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount_point)],
        capture_output=True,
        check=False,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    yield mount_point
    subprocess.run(["umount", str(mount_point)], check=False)


def test_a_full_disk_during_the_checkpoint_write_names_the_file_and_enospc(
    simtown_root: Path, small_disk: Path
) -> None:
    """A real full disk, instead of torch's ``basic_ios::clear: iostream error``."""
    result = run_cli(demo_step_args("fit", simtown_root, small_disk / "out"), timeout_s=300)
    line = assert_input_error(
        result, "queryocc-cli fit", "last.ckpt cannot be written: no space left on device (ENOSPC)"
    )
    assert str(small_disk / "out") in line
    assert not list(small_disk.rglob("*.ckpt"))
