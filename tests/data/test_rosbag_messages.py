"""The ROS message conversions of ``queryocc-import rosbag`` against plain references: raw images
(padded rows, three encodings) decoded back by OpenCV, PointCloud2 fields read by NumPy against
``struct.unpack`` point by point, tf chains against the matrix products, CameraInfo's pixel
convention and models."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from queryocc_pl.data.rosbag_import import camera_topics, default_camera_name, default_info_topic
from queryocc_pl.data.rosbag_messages import (
    FrameTree,
    RosbagMessageError,
    camera_lens,
    image_file,
    point_cloud,
    se3_from_ros,
)


def _raw_image(pixels: np.ndarray, encoding: str, padding: int) -> SimpleNamespace:
    """A ``sensor_msgs/Image`` of ``pixels`` (h, w[, c]) with ``padding`` bytes after each row."""
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    step = rows.shape[1] + padding
    data = np.zeros((h, step), np.uint8)
    data[:, : rows.shape[1]] = rows
    return SimpleNamespace(encoding=encoding, height=h, width=w, step=step, data=data.reshape(-1))


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_images_are_encoded_losslessly_as_png(encoding: str) -> None:
    rng = np.random.default_rng(0)
    channels = 1 if encoding == "mono8" else 3
    pixels = rng.integers(0, 256, (7, 5, channels), dtype=np.uint8)
    data, suffix = image_file(_raw_image(pixels, encoding, padding=3), ".png", "t")
    assert suffix == ".png"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if encoding == "mono8":
        np.testing.assert_array_equal(decoded, pixels[..., 0])
    elif encoding == "rgb8":  # OpenCV files are BGR: the red channel is the last one
        np.testing.assert_array_equal(decoded, pixels[..., ::-1])
    else:
        np.testing.assert_array_equal(decoded, pixels)


def test_compressed_images_keep_their_bytes_and_others_are_refused() -> None:
    ok, jpeg = cv2.imencode(".jpg", np.full((4, 6, 3), 80, np.uint8))
    assert ok
    msg = SimpleNamespace(format="jpeg", data=jpeg.reshape(-1))
    assert image_file(msg, ".png", "t") == (jpeg.tobytes(), ".jpg")
    with pytest.raises(RosbagMessageError, match=r"/cam at 5 ns: CompressedImage .* neither"):
        image_file(
            SimpleNamespace(format="tiff", data=np.zeros(9, np.uint8)), ".png", "/cam at 5 ns"
        )
    raw = _raw_image(np.zeros((2, 2, 3), np.uint8), "rgb16", 0)
    with pytest.raises(RosbagMessageError, match=r"encoding 'rgb16' is not read"):
        image_file(raw, ".png", "t")


def _cloud(points: list[tuple[float, float, float, float]], big_endian: bool) -> SimpleNamespace:
    """A PointCloud2 of 2 rows: x, y, z float32 at 0, 4, 8, a pad, intensity float64 at 16, a
    24-byte point and 4 bytes of row padding."""
    order = ">" if big_endian else "<"
    rows = []
    for row in (points[:2], points[2:]):
        packed = b"".join(struct.pack(f"{order}fff4xd", *p) for p in row)
        rows.append(packed + b"\x00" * 4)
    fields = [
        SimpleNamespace(name=n, offset=o, datatype=t, count=1)
        for n, o, t in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 8))
    ]
    return SimpleNamespace(
        fields=fields, is_bigendian=big_endian, point_step=24, row_step=52, height=2, width=2,
        data=np.frombuffer(b"".join(rows), np.uint8),
    )  # fmt: skip


@pytest.mark.parametrize("big_endian", [False, True])
def test_point_clouds_are_read_by_field_offset_and_type(big_endian: bool) -> None:
    points = [
        (1.5, -2.0, 0.25, 7.0),
        (np.nan, 0.0, 0.0, 1.0),
        (3.0, 4.0, 5.0, 0.5),
        (-1, -2, -3, 9),
    ]
    msg = _cloud(points, big_endian)
    got = point_cloud(msg, "t")
    # plain reference: each point unpacked with struct at its row and offset, NaN points dropped
    order = ">" if big_endian else "<"
    raw = msg.data.tobytes()
    expected = []
    for row in range(2):
        for col in range(2):
            start = row * 52 + col * 24
            x, y, z = struct.unpack_from(f"{order}fff", raw, start)
            (intensity,) = struct.unpack_from(f"{order}d", raw, start + 16)
            if np.isfinite([x, y, z]).all():
                expected.append((x, y, z, intensity))
    assert got.dtype == np.float32
    assert got.shape == (3, 4)
    np.testing.assert_array_equal(got, np.asarray(expected, np.float32))
    msg.fields = msg.fields[:2]
    with pytest.raises(RosbagMessageError, match=r"needs fields x, y, z; it has \['x', 'y'\]"):
        point_cloud(msg, "t")


def _ros_transform(matrix: np.ndarray) -> tuple[SimpleNamespace, SimpleNamespace]:
    x, y, z, w = Rotation.from_matrix(matrix[:3, :3]).as_quat()
    translation = SimpleNamespace(x=matrix[0, 3], y=matrix[1, 3], z=matrix[2, 3])
    return translation, SimpleNamespace(x=x, y=y, z=z, w=w)


def _random_se3(rng: np.random.Generator) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    out[:3, 3] = rng.uniform(-2, 2, 3)
    return out


def test_tf_chains_compose_edges_either_way() -> None:
    rng = np.random.default_rng(1)
    base_SE3_cam, cam_SE3_optical, lidar_SE3_base = (_random_se3(rng) for _ in range(3))
    tree = FrameTree()
    for parent, child, matrix in (
        ("base", "cam", base_SE3_cam),
        ("cam", "optical", cam_SE3_optical),
        ("lidar", "base", lidar_SE3_base),  # an edge pointing the other way
    ):
        tree.add(parent, child, se3_from_ros(*_ros_transform(matrix), "t"))
    np.testing.assert_allclose(
        tree.chain("base", "optical", "t"), base_SE3_cam @ cam_SE3_optical, atol=1e-12
    )
    np.testing.assert_allclose(
        tree.chain("lidar", "optical", "t"),
        lidar_SE3_base @ base_SE3_cam @ cam_SE3_optical,
        atol=1e-12,
    )
    tree.add("map", "gps", np.eye(4))
    with pytest.raises(RosbagMessageError) as info:
        tree.chain("base", "gps", "the gps")
    assert str(info.value).startswith(
        "no tf chain from base frame 'base' to 'gps' (the gps): 'base' reaches ['base', 'cam', "
        "'lidar', 'optical']; not connected to it: ['gps', 'map']"
    )


def test_a_non_unit_quaternion_is_refused() -> None:
    translation = SimpleNamespace(x=0.0, y=0.0, z=0.0)
    with pytest.raises(RosbagMessageError, match=r"/tf_static a -> b: rotation quaternion"):
        se3_from_ros(translation, SimpleNamespace(x=0.0, y=0.0, z=0.0, w=0.9), "/tf_static a -> b")


def _info(model: str, d: list[float], ros1: bool = False) -> SimpleNamespace:
    """A CameraInfo (ROS 2 field names, or ROS 1's upper-case ``K``, ``D``)."""
    k = [100.0, 0.0, 79.5, 0.0, 101.0, 44.5, 0.0, 0.0, 1.0]
    fields = {"K": k, "D": d} if ros1 else {"k": k, "d": d}
    return SimpleNamespace(distortion_model=model, width=160, height=90, **fields)


def test_camera_info_models_and_pixel_convention() -> None:
    lens = camera_lens(_info("plumb_bob", [-0.2, 0.05, 0.001, 0.0, -0.004]), "t")
    assert lens.model == "opencv"
    # OpenCV's pixel centres at integers -> the project's at +0.5
    np.testing.assert_array_equal(lens.intrinsics, [[100, 0, 80], [0, 101, 45], [0, 0, 1]])
    assert (lens.width_px, lens.height_px) == (160, 90)
    assert camera_lens(_info("plumb_bob", [0.0] * 5, ros1=True), "t").model == "pinhole"
    assert camera_lens(_info("rational_polynomial", [0.1] * 8), "t").distortion == (0.1,) * 8
    assert camera_lens(_info("equidistant", [0.03, -0.01, 0.0, 0.0]), "t").model == "fisheye"
    with pytest.raises(RosbagMessageError, match=r"cam_info: distortion_model 'fov' is not read"):
        camera_lens(_info("fov", [0.5]), "cam_info")
    with pytest.raises(RosbagMessageError, match=r"\(equidistant\): model fisheye takes 4"):
        camera_lens(_info("equidistant", [0.1] * 5), "t")


def test_camera_names_and_info_topics_from_the_image_topics() -> None:
    assert default_camera_name("/cam_front/image_raw/compressed") == "cam_front"
    assert default_camera_name("/sensors/left/image_rect_color") == "sensors_left"
    assert default_info_topic("/cam_front/image_raw/compressed") == "/cam_front/camera_info"
    assert default_info_topic("/image_raw") == "/camera_info"
    (cam,) = camera_topics(["/a/image_raw=front"], ["/a/info"])
    assert (cam.topic, cam.name, cam.info_topic) == ("/a/image_raw", "front", "/a/info")
    with pytest.raises(ValueError, match=r"camera name\(s\) \['a'\] repeated"):
        camera_topics(["/a/image_raw", "/a/image_raw/compressed"], None)
