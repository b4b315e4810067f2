"""nuPlan readers without a database: the restricted unpickler, the PCD parser, log lists."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from queryocc_pl.data.nuplan_dataset import read_nuplan_lidar, read_pcd
from queryocc_pl.data.nuplan_db import UnsafePickleError, load_pickled_array, read_log_list

WHERE = "nuPlan x.db table 'camera', column 'intrinsic', token 0011223344556677"


class _Evil:
    """Pickles to a call of ``os.system`` that would create ``marker``; must never be resolved."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _make_pcd(path: Path, points: np.ndarray, encoding: str = "binary") -> None:
    """Write ``points`` (structured x y z intensity ring lidar_info float32) as a PCD file."""
    fields = points.dtype.names
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join('4' for _ in fields)}\n"
        f"TYPE {' '.join('F' for _ in fields)}\nCOUNT {' '.join('1' for _ in fields)}\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA {encoding}\n"
    )
    if encoding == "binary":
        body = points.tobytes() + b"\x00" * 16  # real files carry padding after the points
    else:
        body = "\n".join(" ".join(f"{row[f]:.6f}" for f in fields) for row in points).encode()
    path.write_bytes(header.encode() + body)


def _make_points(n: int = 7) -> np.ndarray:
    dtype = np.dtype([(f, "<f4") for f in ("x", "y", "z", "intensity", "ring", "lidar_info")])
    out = np.zeros(n, dtype=dtype)
    for i, f in enumerate(dtype.names):
        out[f] = np.arange(n, dtype=np.float32) * (i + 1) + 0.25
    return out


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_numpy_arrays_load_through_the_restricted_unpickler(protocol: int) -> None:
    k = np.array([[1545.0, 0.0, 960.0], [0.0, 1545.0, 560.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(
        load_pickled_array(pickle.dumps(k, protocol=protocol), (3, 3), WHERE), k
    )
    quat = np.array([0.5, -0.5, 0.5, -0.5], dtype=np.float32)
    np.testing.assert_array_equal(
        load_pickled_array(pickle.dumps(quat, protocol=protocol), (4,), WHERE), quat
    )
    # distortion is a plain list (sometimes of numpy scalars)
    values = [-0.35, 0.12, np.float64(0.001), 0.0, -0.02]
    loaded = load_pickled_array(pickle.dumps(values, protocol=protocol), None, WHERE)
    np.testing.assert_allclose(loaded, [-0.35, 0.12, 0.001, 0.0, -0.02])


def test_a_pickle_referencing_os_system_is_refused_with_table_column_and_token(
    tmp_path: Path,
) -> None:
    marker = tmp_path / "ran"
    blob = pickle.dumps(_Evil(marker))
    assert b"system" in blob
    with pytest.raises(
        UnsafePickleError,
        match=r"table 'camera', column 'intrinsic', token 0011223344556677.*system",
    ):
        load_pickled_array(blob, (3, 3), WHERE)
    assert not marker.exists()
    builtin_eval = pickle.dumps(eval)  # a bare global that is not allowed either
    with pytest.raises(UnsafePickleError, match=r"builtins\.eval"):
        load_pickled_array(builtin_eval, (3, 3), WHERE)


def test_bad_values_are_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"expected shape \(3, 3\), got \(2, 2\)"):
        load_pickled_array(pickle.dumps(np.eye(2)), (3, 3), WHERE)
    with pytest.raises(ValueError, match="non-finite"):
        load_pickled_array(pickle.dumps([0.0, float("nan"), 1.0]), (3,), WHERE)
    with pytest.raises(ValueError, match="corrupt pickle"):
        load_pickled_array(pickle.dumps(np.eye(3))[:-9], (3, 3), WHERE)
    with pytest.raises(ValueError, match="empty"):
        load_pickled_array(None, (3,), WHERE)
    with pytest.raises(ValueError, match="expected numbers"):
        load_pickled_array(pickle.dumps(["a", "b", "c"]), (3,), WHERE)


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_pcd_parser_round_trips_a_written_file(tmp_path: Path, encoding: str) -> None:
    points = _make_points()
    path = tmp_path / f"cloud_{encoding}.pcd"
    _make_pcd(path, points, encoding)
    cloud = read_pcd(path)
    assert cloud.dtype.names == ("x", "y", "z", "intensity", "ring", "lidar_info")
    assert len(cloud) == 7
    for f in points.dtype.names:
        np.testing.assert_allclose(cloud[f], points[f], rtol=0, atol=1e-6)
    xyz = read_nuplan_lidar(path)
    assert xyz.shape == (7, 3)
    np.testing.assert_allclose(xyz[3], [3.25, 6.25, 9.25], atol=1e-6)


def test_pcd_parser_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "short.pcd"
    _make_pcd(path, _make_points())
    data = path.read_bytes()
    header_end = data.index(b"DATA binary\n") + len("DATA binary\n")
    path.write_bytes(data[: header_end + 24 * 3])  # 3 of 7 points
    with pytest.raises(ValueError, match=r"short\.pcd: PCD body has 72 bytes, 168 expected"):
        read_pcd(path)
    compressed = tmp_path / "compressed.pcd"
    compressed.write_bytes(
        data[:header_end].replace(b"DATA binary", b"DATA binary_compressed") + b"\x00" * 8
    )
    with pytest.raises(ValueError, match="binary_compressed"):
        read_pcd(compressed)
    with pytest.raises(FileNotFoundError, match=r"missing.pcd"):
        read_pcd(tmp_path / "missing.pcd")


def test_log_lists_from_yaml_text_and_lists(tmp_path: Path) -> None:
    navsim = tmp_path / "navtest.yaml"
    navsim.write_text(
        "_target_: navsim.common.dataclasses.SceneFilter\nlog_names:\n  - log_a\n  - log_b\n"
    )
    assert read_log_list(navsim) == ["log_a", "log_b"]
    plain = tmp_path / "logs.yaml"
    plain.write_text("- log_c\n")
    assert read_log_list(str(plain)) == ["log_c"]
    text = tmp_path / "logs.txt"
    text.write_text("# NAVSIM subset\nlog_d\n\nlog_e  # comment\n")
    assert read_log_list(text) == ["log_d", "log_e"]
    assert read_log_list(["x", "y"]) == ["x", "y"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("log_names: 3\n")
    with pytest.raises(ValueError, match=r"bad.yaml"):
        read_log_list(bad)
    with pytest.raises(FileNotFoundError, match=r"nowhere.txt"):
        read_log_list(tmp_path / "nowhere.txt")
