"""``export_model``: the graphs run in onnxruntime and answer as PyTorch does; the sidecar says
what a runtime needs; what does not export is named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from queryocc_pl.deploy.export import GraphExportError, export_graph, export_model, file_sha256
from queryocc_pl.deploy.graphs import SceneEncoderGraph, VoxelGridGraph
from queryocc_pl.deploy.sidecar import SIDECAR_NAME, DeploySidecar
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import load_network_config
from queryocc_pl.model.rendering import RenderingConfig

REPO = Path(__file__).resolve().parents[2]
#: onnxruntime vs eager PyTorch, float32 (measured on the tiny export: ~1e-6 of the range)
ATOL_REL = 1e-4


def _close(onnx_value: np.ndarray, torch_value: torch.Tensor, rel: float = ATOL_REL) -> None:
    reference = torch_value.float().numpy()
    scale = max(float(np.abs(reference).max()), 1e-6)
    assert onnx_value.shape == reference.shape
    assert float(np.abs(onnx_value - reference).max()) <= rel * scale


def _close_but_near_the_ego(onnx_value: np.ndarray, torch_value: torch.Tensor) -> None:
    """The paper-size BEV: the 99th percentile of the differences within 1e-3 of the range, all
    but 1 % of the values within 1e-3, none beyond 5 %.

    Measured at 6 x 224 x 704 (random ConvNeXt-B, 2-core CPUs): the median difference is 3e-6 of
    the range, the 99th percentile 2e-5 in most runs and 2.3e-4 in one of four on another
    machine, the 99.99th 8e-5; the largest (0.04-0.12 % in three runs, 0.8 % in another) lie in
    cells within ~6 m of the ego, where the most lifted points are summed into one cell:
    onnxruntime's multi-threaded scatter-add sums them in another order than PyTorch, and in
    another order from run to run (two runs on the same input and graph differ by 0.12 %); the
    BEV convolutions and the deformable attention spread such a difference to the cells around
    it. A wrong operator shifts the bulk by far more than 1e-3 of the range (its values are
    O(1) off), which the percentile catches; onnxruntime runs on one thread here, so a run is
    not also a race between its threads."""
    reference = torch_value.float().numpy()
    scale = max(float(np.abs(reference).max()), 1e-6)
    assert onnx_value.shape == reference.shape
    relative = np.abs(onnx_value - reference) / scale
    print(
        f"BEV relative differences: q50 {np.quantile(relative, 0.5):.2e}, q99 "
        f"{np.quantile(relative, 0.99):.2e}, > 1e-3 {(relative > 1e-3).mean():.2e}, max "
        f"{relative.max():.2e}"
    )
    assert float(np.quantile(relative, 0.99)) <= 1e-3
    assert float((relative > 1e-3).mean()) <= 1e-2
    assert float(relative.max()) <= 5e-2


@pytest.mark.slow  # the shared tiny export: ~50 s of 2 cores (make test-all)
def test_sidecar_states_inputs_dynamic_axes_and_contract(tiny_export: Path) -> None:
    sidecar = DeploySidecar.read(tiny_export)
    data = json.loads((tiny_export / SIDECAR_NAME).read_text())
    assert data["schema"] == "queryocc-deploy/1"
    assert sidecar.opset >= 17
    for role, graph in sidecar.graphs.items():
        path = tiny_export / graph.file
        assert file_sha256(path) == graph.sha256, role
        assert all(op.version >= 17 for op in onnx.load(str(path)).opset_import if not op.domain)
    images = sidecar.input_spec("encoder", "images")
    assert images.shape == ("b", "n_cams", 3, 32, 64)
    assert images.dtype == "float32"
    assert sidecar.input_spec("decoder", "queries").shape == ("b", "q", 4)
    labels = sidecar.graphs["voxels"].outputs[1]
    assert (labels.name, labels.shape, labels.dtype) == ("labels", ("b", 200, 200, 16), "uint8")
    assert sidecar.batch is None
    assert sidecar.num_cameras is None
    assert sidecar.cameras == ("CAM_FRONT", "CAM_BACK", "CAM_LEFT")
    assert (sidecar.image["height_px"], sidecar.image["width_px"]) == (32, 64)
    assert sidecar.image["mean"] == pytest.approx([0.485, 0.456, 0.406])
    assert sidecar.voxel_grid["shape"] == [200, 200, 16]
    assert sidecar.voxel_grid["voxel_size_m"] == pytest.approx(0.4)
    assert sidecar.classes["train_to_occ3d"][11] == 13  # sidewalk
    assert sidecar.occ_threshold == pytest.approx(0.5)
    assert sidecar.semantics == "decoder_head"
    assert sidecar.model["network"]["hidden_dim"] == 16


@pytest.mark.slow  # the shared tiny export: ~50 s of 2 cores (make test-all)
@torch.no_grad()
def test_graphs_in_onnxruntime_answer_as_pytorch_at_other_batch_and_camera_counts(
    tiny_module, deployed, make_rig, rig_feeds
) -> None:
    model = deployed(providers=["CPUExecutionProvider"])
    rig = make_rig(batch=3, cameras=2, seed=4)  # traced at 2 x 3: both axes are dynamic
    torch_bev = SceneEncoderGraph(tiny_module)(*rig)
    bev = model.encode(rig_feeds(rig))
    _close(bev, torch_bev)
    queries = torch.randn(3, 777, 4) * 25.0
    out = model.decode(bev, queries.numpy())
    expected = tiny_module.network.decoder(torch.from_numpy(bev), queries)
    for name in ("occ_logit", "sem_logits", "vfm"):
        _close(out[name], getattr(expected, name))
    prob, labels = model.voxels(bev[:1])
    torch_prob, torch_labels = VoxelGridGraph(tiny_module)(torch.from_numpy(bev[:1]))
    _close(prob, torch_prob)
    agreement = float((labels == torch_labels.numpy()).mean())
    assert agreement >= 0.9999, agreement
    assert labels.dtype == np.uint8


class _EncodeScene(nn.Module):
    """The network's own ``encode_scene``, padded-camera selection included."""

    def __init__(self, module) -> None:
        super().__init__()
        self.network = module.network

    def forward(self, images, intrinsics, ego_SE3_cam, cam_time_s) -> torch.Tensor:
        mask = torch.ones(images.shape[:2], dtype=torch.bool)
        rig = CameraRig(images, mask, intrinsics, ego_SE3_cam, cam_time_s)
        return self.network.encode_scene(rig).bev


def test_a_graph_that_does_not_export_is_named_in_one_line(
    tmp_path: Path, tiny_module, make_rig, tracing
) -> None:
    # ImageEncoder's skip_padded_cameras selection (a boolean mask, data-dependent size) is what
    # the deploy wrapper leaves out; exported as is, torch.export refuses it
    with pytest.raises(GraphExportError) as caught:
        export_graph(
            _EncodeScene(tiny_module).eval(),
            make_rig(batch=2, cameras=3),
            tmp_path / "bad.onnx",
            label="encoder",
            input_names=("images", "intrinsics", "ego_SE3_cam", "cam_time_s"),
            output_names=("bev",),
            dynamic_shapes=None,
            opset=18,
        )
    message = str(caught.value)
    assert message.startswith("the encoder graph does not export to ONNX at ")
    assert "data-dependent" in message
    assert "\n" not in message
    assert len(message) < 800
    assert not (tmp_path / "bad.onnx").exists()


@pytest.mark.slow  # a second export (~25 s on 2 cores); the wrapper's equality: test_graphs.py
@torch.no_grad()
def test_rendering_mode_module_exports_with_its_semantics(
    tmp_path: Path, make_module, make_rig, rig_feeds, tracing
) -> None:
    from queryocc_pl.deploy.runtime import DeployedModel

    module = make_module(
        seed=6, supervision_mode="rendering", rendering=RenderingConfig(sem_mlp_layers=2)
    )
    export_model(
        module, tmp_path, image_hw=(32, 64), cameras=("A", "B", "C"), batch=1, num_cameras=3
    )
    model = DeployedModel(
        tmp_path, providers=["CPUExecutionProvider"], roles=("encoder", "decoder")
    )
    assert model.sidecar.semantics == "rendering_mlp"
    assert model.sidecar.batch == 1
    rig = make_rig(batch=1, cameras=3, seed=6)
    bev = model.encode(rig_feeds(rig))
    queries = torch.randn(1, 500, 4) * 20.0
    out = model.decode(bev, queries.numpy())
    scene = type("Scene", (), {"bev": torch.from_numpy(bev)})()
    _prob, ids = module.field_outputs(scene, queries)
    agreement = float((out["sem_logits"].argmax(-1) == ids.numpy()).mean())
    assert agreement >= 0.998, agreement
    with pytest.raises(QueryOccInputError, match=r"encoder input 'images': shape \(2, 3, 3"):
        model.encode(rig_feeds(make_rig(batch=2, cameras=3)))  # exported for batch 1


def test_a_half_network_keeps_the_geometry_in_float32(make_module) -> None:
    """What the model computes in float32 under any precision stays float32 in a float16
    export; every other weight is half, and the float32 module is not touched."""
    from queryocc_pl.deploy.export import half_network

    module = make_module(seed=2)
    half = half_network(module)
    float32 = {
        name
        for name, tensor in [*half.named_parameters(), *half.named_buffers()]
        if tensor.is_floating_point() and tensor.dtype == torch.float32
    }
    expected = {"voxel_queries", "network.lcs.depth_bins_m"}
    assert expected <= float32
    assert all(
        name in expected
        or name.startswith("network.lcs.point_encoding.")
        or name.endswith("fourier.frequencies")
        or name == "loss.class_weight"
        for name in float32
    ), sorted(float32)
    assert next(half.network.encoder.calibration.mlp.parameters()).dtype == torch.float16
    assert half.network.decoder.occ_head.weight.dtype == torch.float16
    assert next(module.parameters()).dtype == torch.float32


@pytest.mark.slow  # a float16 export (~25 s on 2 cores)
@torch.no_grad()
def test_float16_export_runs_in_onnxruntime_near_the_float32_module(
    tmp_path: Path, make_module, make_rig, rig_feeds, tracing
) -> None:
    """Half weights, images, BEV and outputs; float32 calibration and queries; onnxruntime's
    CPU provider runs every node, and the voxel labels agree with the float32 PyTorch module's
    (figures measured on the demo checkpoint: docs/deploy.md)."""
    from queryocc_pl.deploy.runtime import DeployedModel

    module = make_module(seed=4)
    export_model(
        module,
        tmp_path,
        image_hw=(32, 64),
        cameras=("A", "B", "C"),
        batch=1,
        num_cameras=3,
        dtype="float16",
        voxel_chunk_size=640_000,
    )
    model = DeployedModel(tmp_path, providers=["CPUExecutionProvider"])
    assert model.sidecar.dtype == "float16"
    encoder = {spec.name: spec.dtype for spec in model.sidecar.graphs["encoder"].inputs}
    assert encoder == {
        "images": "float16",
        "intrinsics": "float32",
        "ego_SE3_cam": "float32",
        "cam_time_s": "float32",
    }
    decoder = {spec.name: spec.dtype for spec in model.sidecar.graphs["decoder"].inputs}
    assert decoder == {"bev": "float16", "queries": "float32"}
    rig = make_rig(batch=1, cameras=3, seed=4)
    bev = model.encode(rig_feeds(rig))
    assert bev.dtype == np.float16
    reference = SceneEncoderGraph(module)(*rig)
    scale = float(reference.abs().max())
    assert float(np.abs(bev.astype(np.float32) - reference.numpy()).max()) <= 1e-2 * scale
    prob, labels = model.voxels(bev)
    assert prob.dtype == np.float32
    _, reference_labels = VoxelGridGraph(module)(reference)
    agreement = float((labels == reference_labels.numpy()).mean())
    # random weights: many near-ties of the threshold and the arg-max (0.9987 measured here;
    # a trained checkpoint agrees on 99.996 %, docs/deploy.md)
    assert agreement >= 0.995, agreement


def _paper_module():
    from queryocc_pl.model.lightning_module import QueryOccModule

    network = load_network_config(REPO / "configs" / "model" / "queryocc.yaml")
    network.encoder.pretrained = False  # random init: no hub access in tests
    torch.manual_seed(0)
    return QueryOccModule(network=network).eval()


@pytest.mark.slow
@torch.no_grad()
def test_paper_config_exports_at_224x704_and_matches_pytorch(
    tmp_path: Path, make_rig, rig_feeds, tracing
) -> None:
    """configs/model/queryocc.yaml (ConvNeXt-B, 625^2 BEV, 4 deformable layers; random init) at
    the paper's 6 x 224 x 704 (about 8 minutes of 2 cores: ``slow``)."""
    from queryocc_pl.deploy.runtime import DeployedModel

    module = _paper_module()
    image_hw, cameras = (224, 704), 6
    names = tuple(f"CAM_{i}" for i in range(cameras))
    sidecar = export_model(
        module, tmp_path, image_hw=image_hw, cameras=names, batch=1, num_cameras=cameras
    )
    assert sidecar.input_spec("encoder", "images").shape == (1, cameras, 3, *image_hw)
    assert sidecar.graphs["encoder"].outputs[0].shape == (1, 160, 625, 625)
    model = DeployedModel(
        tmp_path, providers=["CPUExecutionProvider"], threads=1, roles=("encoder", "decoder")
    )
    rig = make_rig(batch=1, cameras=cameras, image_hw=image_hw, seed=7)
    torch_bev = SceneEncoderGraph(module)(*rig)
    bev = model.encode(rig_feeds(rig))
    _close_but_near_the_ego(bev, torch_bev)
    queries = torch.randn(1, 2000, 4) * 30.0
    out = model.decode(bev, queries.numpy())
    expected = module.network.decoder(torch.from_numpy(bev), queries)
    for name in ("occ_logit", "sem_logits"):
        _close(out[name], getattr(expected, name), rel=1e-3)
