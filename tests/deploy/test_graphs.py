"""The exported wrappers equal the module's own PyTorch paths, bit for bit (eager PyTorch)."""

from __future__ import annotations

import torch

from queryocc_pl.deploy.graphs import (
    QueryDecoderGraph,
    SceneEncoderGraph,
    VoxelGridGraph,
    decoder_outputs,
)
from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.metrics.threshold_sweep import occupied_labels
from queryocc_pl.model.rendering import RenderingConfig


def _rig(rig: tuple[torch.Tensor, ...]) -> CameraRig:
    images, intrinsics, ego_SE3_cam, cam_time_s = rig
    mask = torch.ones(images.shape[:2], dtype=torch.bool)
    return CameraRig(images, mask, intrinsics, ego_SE3_cam, cam_time_s)


@torch.no_grad()
def test_encoder_graph_equals_encode_scene_with_every_camera_real(tiny_module, make_rig) -> None:
    # the wrapper skips the padded-camera selection (skip_padded_cameras=True in the config):
    # with every camera real it must change nothing
    assert tiny_module.network.config.encoder.skip_padded_cameras
    rig = make_rig(batch=2, cameras=3, seed=1)
    expected = tiny_module.network.encode_scene(_rig(rig)).bev
    got = SceneEncoderGraph(tiny_module)(*rig)
    assert got.shape == (2, 16, 16, 16)
    assert torch.equal(got, expected)


@torch.no_grad()
def test_voxel_graph_equals_predict_voxels_and_decoder_graph_equals_decode(
    tiny_module, make_rig
) -> None:
    scene = tiny_module.network.encode_scene(_rig(make_rig(batch=1, seed=2)))
    prob, labels = VoxelGridGraph(tiny_module, chunk_size=250_000)(scene.bev)
    expected_prob, expected_labels = tiny_module.voxel_outputs(scene)
    assert prob.shape == labels.shape == (1, 200, 200, 16)
    assert labels.dtype == torch.uint8
    assert torch.equal(prob, expected_prob)
    # predict_voxels is exactly this thresholding of voxel_outputs
    threshold = tiny_module.hparams.occ_threshold
    assert torch.equal(labels, occupied_labels(expected_prob, expected_labels, threshold))
    assert int((labels != 17).sum()) > 0  # some voxels are occupied: the labels were compared
    queries = torch.randn(1, 300, 4) * 30.0
    out = tiny_module.network.decode(scene, queries)
    values = QueryDecoderGraph(tiny_module)(scene.bev, queries)
    assert decoder_outputs(tiny_module) == ("occ_logit", "sem_logits", "vfm")
    for name, value in zip(decoder_outputs(tiny_module), values, strict=True):
        assert torch.equal(value, getattr(out, name)), name


@torch.no_grad()
def test_rendering_mode_semantics_come_from_the_rendering_mlp(make_module, make_rig) -> None:
    module = make_module(
        seed=3, supervision_mode="rendering", rendering=RenderingConfig(sem_mlp_layers=2)
    )
    scene = module.network.encode_scene(_rig(make_rig(seed=3)))
    queries = torch.randn(1, 200, 4) * 20.0
    _occ, sem_logits, _vfm = QueryDecoderGraph(module)(scene.bev, queries)
    _prob, ids = module.field_outputs(scene, queries)
    assert torch.equal(sem_logits.argmax(-1), ids)
    head = module.network.decode(scene, queries).sem_logits
    assert not torch.equal(head.argmax(-1), ids)  # the other head would answer differently
    assert torch.equal(VoxelGridGraph(module)(scene.bev)[1], module.predict_voxels(scene))
