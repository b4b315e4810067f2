"""``torch.onnx.export`` of the three graphs (:mod:`queryocc_pl.deploy.graphs`) and the sidecar.

The exporter is PyTorch's own (``torch.onnx.export(..., dynamo=True)``: ``torch.export`` then the
ONNX Script translation, opset >= 17), nothing hand-written. Each graph is written atomically into
the export folder (``encoder.onnx``, ``decoder.onnx``, ``voxels.onnx``, then ``deploy.json``),
weights inside the file (under ONNX's 2 GB limit: the paper network is 0.37 GB).

Sizes: the batch and the camera count are fixed (the size given) or dynamic (``None``), as the
user chooses; the image size is always fixed (the sidecar records it), the decoder's query count
always dynamic. A dynamic axis is traced with an example of size >= 2 (``torch.export``
specialises sizes 0 and 1).

``float16``: the network is exported from a half-precision copy of the module
(:func:`half_network`): the weights, the images, the BEV and the decoder's outputs are float16;
the geometry stays float32 as the model keeps it under any precision: the calibration inputs
(``intrinsics``, ``ego_SE3_cam``, ``cam_time_s``) and the decoder's ``queries`` (float16 would
round a principal point of 816 px to 0.5 px and a query at 40 m to 3 cm), the lift, its point
encoding and the splat's sum; the voxel graph's ``occ_prob`` is float32 as in PyTorch. The
sidecar lists each input's dtype.

A graph that does not export raises :class:`GraphExportError` with one message naming the graph,
the failing operator or the source line that ``torch.export`` refused, not the exporter's trace.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import logging
import re
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, Final

import onnx
import torch
from torch import Tensor, nn

from queryocc_pl.atomic_io import atomic_path
from queryocc_pl.classes import OCC3D_CLASS_NAMES, OCC3D_FREE_ID, TRAIN_CLASS_NAMES
from queryocc_pl.data.image_transform import IMAGENET_MEAN, IMAGENET_STD
from queryocc_pl.data.nuscenes_index import NUSCENES_CAMERAS
from queryocc_pl.deploy.graphs import (
    DECODER_INPUTS,
    ENCODER_INPUTS,
    ENCODER_OUTPUTS,
    VOXEL_INPUTS,
    VOXEL_OUTPUTS,
    QueryDecoderGraph,
    SceneEncoderGraph,
    VoxelGridGraph,
    decoder_outputs,
)
from queryocc_pl.deploy.sidecar import DTYPES, DeploySidecar, GraphSpec, TensorSpec
from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.model.field_queries import uses_rendering_semantics

log = logging.getLogger(__name__)

#: the opset the graphs are exported at by default, and the lowest accepted
DEFAULT_OPSET: Final[int] = 18
MIN_OPSET: Final[int] = 17
#: the ONNX files of an export, by graph role
GRAPH_FILES: Final[dict[str, str]] = {
    "encoder": "encoder.onnx",
    "decoder": "decoder.onnx",
    "voxels": "voxels.onnx",
}
#: example sizes of dynamic axes while tracing (>= 2: torch.export specialises 0 and 1)
_EXAMPLE_BATCH: Final[int] = 2
_EXAMPLE_QUERIES: Final[int] = 1024
_TORCH_DTYPES: Final[dict[str, torch.dtype]] = {"float32": torch.float32, "float16": torch.float16}


class GraphExportError(ConfigError):
    """A graph of the network does not export to ONNX (the message names the graph and the
    operator or source line)."""


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def explain_export_failure(graph: str, err: BaseException) -> str:
    """One line on why ``graph`` did not export, from the exporter's (long) error.

    ``torch.export`` refusals name the source line that raised (``The following call raised this
    error``) and the guard; translation failures name the ATen operator without an ONNX
    decomposition.
    """
    text = str(err)
    ops = sorted(set(re.findall(r"\baten[.:]{1,2}[A-Za-z_][\w.]*", text)))
    summary = ""
    match = re.search(r"## Exception summary\s*\n\s*\n?(.+)", text)
    if match:
        summary = match.group(1).strip()
    else:
        summary = next((line.strip() for line in text.splitlines() if line.strip()), "")
    summary = re.sub(r"\x1b\[[0-9;]*m", "", summary)
    summary = re.sub(r"^<class '([\w.]+)'>", lambda m: m.group(1).rsplit(".", 1)[-1], summary)
    call = re.search(
        r'The following call raised this error:\s*\n\s*File "([^"]+)", line (\d+)', text
    )
    where = f" at {Path(call.group(1)).name}:{call.group(2)}" if call else ""
    source = ""
    if call:
        after = text[call.end() :].splitlines()
        source = next((f" ({line.strip()})" for line in after if line.strip()), "")
    named = f" (operator {', '.join(ops[:3])})" if ops and not call else ""
    return (
        f"the {graph} graph does not export to ONNX{named}{where}{source}: {summary[:300]}"
    ).strip()


def export_graph(
    graph: nn.Module,
    args: tuple[Tensor, ...],
    path: Path,
    *,
    label: str,
    input_names: Sequence[str],
    output_names: Sequence[str],
    dynamic_shapes: dict[str, dict[int, Any]] | None,
    opset: int,
) -> Path:
    """Export ``graph`` traced at ``args`` to ``path`` (atomically) with PyTorch's exporter.

    Raises:
        GraphExportError: the graph does not export (:func:`explain_export_failure`).
    """
    started = time.perf_counter()
    chatter = io.StringIO()  # the exporter prints its steps to stdout: kept off the JSON there
    try:
        with contextlib.redirect_stdout(chatter), warnings.catch_warnings():
            # "The axis name: b will not be used, since it shares the same shape constraints"
            warnings.filterwarnings("ignore", message=".*axis name.*", category=UserWarning)
            program = torch.onnx.export(
                graph,
                args,
                dynamo=True,
                input_names=list(input_names),
                output_names=list(output_names),
                dynamic_shapes=dynamic_shapes,
                opset_version=opset,
                external_data=False,
                verbose=False,
            )
    except Exception as err:  # the exporter raises its own error classes per step
        log.debug("export: %s graph, the exporter's output:\n%s", label, chatter.getvalue())
        raise GraphExportError(explain_export_failure(label, err)) from err
    if program is None:  # only the TorchScript path returns None
        raise GraphExportError(f"the {label} graph: torch.onnx.export returned no program")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".tmp.onnx") as tmp:
        program.save(str(tmp))
    log.info("export: %s graph -> %s (%.1f s)", label, path, time.perf_counter() - started)
    return path


def _dim_of(dim: onnx.TensorShapeProto.Dimension) -> int | str:
    return dim.dim_param if dim.HasField("dim_param") else int(dim.dim_value)


def _specs(values: Sequence[onnx.ValueInfoProto]) -> tuple[TensorSpec, ...]:
    """The name, shape and NumPy dtype name of graph inputs or outputs, as the file states."""
    out = []
    for value in values:
        tensor = value.type.tensor_type
        dtype = onnx.helper.tensor_dtype_to_np_dtype(tensor.elem_type).name
        out.append(TensorSpec(value.name, tuple(_dim_of(d) for d in tensor.shape.dim), dtype))
    return tuple(out)


def graph_spec(path: Path) -> GraphSpec:
    """The sidecar entry of a written ONNX file (shapes read back from the file)."""
    model = onnx.load(str(path), load_external_data=False)
    return GraphSpec(
        path.name, file_sha256(path), _specs(model.graph.input), _specs(model.graph.output)
    )


def example_rig(
    batch: int, cameras: int, image_hw: tuple[int, int], dtype: torch.dtype
) -> tuple[Tensor, ...]:
    """Plausible encoder inputs (values do not shape the trace: no data-dependent branch)."""
    height, width = image_hw
    generator = torch.Generator().manual_seed(0)
    images = torch.randn(batch, cameras, 3, height, width, generator=generator)
    intrinsics = torch.tensor(
        [[width / 2.0, 0.0, width / 2.0], [0.0, width / 2.0, height / 2.0], [0.0, 0.0, 1.0]]
    ).expand(batch, cameras, 3, 3)
    ego_SE3_cam = torch.eye(4).expand(batch, cameras, 4, 4).clone()
    ego_SE3_cam[..., :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    cam_time_s = torch.zeros(batch, cameras)
    calibration = (intrinsics, ego_SE3_cam, cam_time_s)  # float32 in every export (module doc)
    return (images.contiguous().to(dtype), *(t.contiguous() for t in calibration))


def _network_dtype(module: Any, dtype: str) -> Any:
    """The module in ``dtype``: itself for float32, a half-precision copy for float16 whose
    geometry stays float32 (:func:`half_network`)."""
    if dtype not in DTYPES:
        raise ConfigError(f"--dtype {dtype!r}: expected one of {DTYPES}")
    if dtype == "float32":
        return module
    return half_network(module)


def half_network(module: Any) -> Any:
    """A half-precision copy of ``module`` in which what the model computes in float32 under any
    precision stays float32: the voxel-centre queries, the depth bins, every Fourier encoding's
    frequencies (their outputs are cast to the consuming layer's weights) and the lift's point
    encoding, whose output the splat sums in float32 (the encoder graph casts the splatted BEV to
    half before the BEV stage)."""
    from queryocc_pl.model.point_encoding import FourierFeatures

    half = copy.deepcopy(module).half()
    half.voxel_queries = module.voxel_queries.float()
    lcs = half.network.lcs
    lcs.depth_bins_m = module.network.lcs.depth_bins_m.float()
    if lcs.point_encoding is not None:
        lcs.point_encoding.float()
    for child in half.modules():
        if isinstance(child, FourierFeatures):
            child.frequencies = child.frequencies.float()
    return half


def export_model(
    module: Any,
    out_dir: Path,
    *,
    image_hw: tuple[int, int],
    cameras: Sequence[str] = NUSCENES_CAMERAS,
    batch: int | None = None,
    num_cameras: int | None = None,
    dtype: str = "float32",
    opset: int = DEFAULT_OPSET,
    voxel_chunk_size: int | None = None,
    checkpoint: Path | None = None,
    config_files: Sequence[str] = (),
) -> DeploySidecar:
    """Export ``module``'s encoder, decoder and voxel-grid graphs and ``deploy.json`` into
    ``out_dir``.

    Args:
        module: a :class:`~queryocc_pl.model.lightning_module.QueryOccModule` with its weights.
        out_dir: the export folder (created).
        image_hw: the network input ``(H, W)`` px (the data config's ``image_size``).
        cameras: the camera order of the rig, recorded in the sidecar.
        batch: a fixed batch size, or None for a dynamic batch.
        num_cameras: a fixed camera count, or None for a dynamic one; a fixed count must match
            ``cameras``.
        dtype: ``float32`` or ``float16``.
        opset: the ONNX opset (>= 17).
        voxel_chunk_size: queries per decoder pass in the voxel graph (default: the module's
            ``eval_chunk_size``).
        checkpoint: the checkpoint file the weights came from (its sha256 is recorded).
        config_files: the config files given, recorded.

    Raises:
        GraphExportError: a graph does not export.
        ConfigError: an invalid size, dtype or opset.
    """
    if opset < MIN_OPSET:
        raise ConfigError(f"--opset {opset}: the graphs need opset >= {MIN_OPSET}")
    for name, size in (("--batch", batch), ("--cameras", num_cameras)):
        if size is not None and size < 1:
            raise ConfigError(f"{name} {size}: expected a positive size or 'dynamic'")
    if num_cameras is not None and num_cameras != len(cameras):
        raise ConfigError(
            f"--cameras {num_cameras}: the rig has {len(cameras)} cameras ({', '.join(cameras)})"
        )
    height, width = image_hw
    stride = module.network.feature_stride
    if height % 16 or width % 16:
        raise ConfigError(f"image size {height}x{width}: H and W must be divisible by 16")
    out_dir = Path(out_dir)
    module = _network_dtype(module.eval(), dtype)
    torch_dtype = _TORCH_DTYPES[dtype]
    b = batch if batch is not None else _EXAMPLE_BATCH
    n = num_cameras if num_cameras is not None else max(len(cameras), 2)
    batch_dim = torch.export.Dim("b", min=1, max=1024) if batch is None else None
    cams_dim = torch.export.Dim("n_cams", min=1, max=64) if num_cameras is None else None

    def axes(*dims: Any) -> dict[int, Any]:
        return {i: d for i, d in enumerate(dims) if d is not None}

    with torch.no_grad():
        rig = example_rig(b, n, image_hw, torch_dtype)
        encoder = SceneEncoderGraph(module).eval()
        rig_axes = axes(batch_dim, cams_dim)
        export_graph(
            encoder,
            rig,
            out_dir / GRAPH_FILES["encoder"],
            label="encoder",
            input_names=ENCODER_INPUTS,
            output_names=ENCODER_OUTPUTS,
            dynamic_shapes=dict.fromkeys(ENCODER_INPUTS, rig_axes) if rig_axes else None,
            opset=opset,
        )
        bev = encoder(*rig)
        queries = _example_queries(b)
        bev_axes = axes(batch_dim)
        outputs = decoder_outputs(module)
        export_graph(
            QueryDecoderGraph(module).eval(),
            (bev, queries),
            out_dir / GRAPH_FILES["decoder"],
            label="decoder",
            input_names=DECODER_INPUTS,
            output_names=outputs,
            dynamic_shapes={
                "bev": bev_axes,
                "queries": axes(batch_dim, torch.export.Dim("q", min=2, max=1 << 24)),
            },
            opset=opset,
        )
        export_graph(
            VoxelGridGraph(module, voxel_chunk_size).eval(),
            (bev,),
            out_dir / GRAPH_FILES["voxels"],
            label="voxels",
            input_names=VOXEL_INPUTS,
            output_names=VOXEL_OUTPUTS,
            dynamic_shapes={"bev": bev_axes} if bev_axes else None,
            opset=opset,
        )
    graphs = {role: graph_spec(out_dir / name) for role, name in GRAPH_FILES.items()}
    sidecar = DeploySidecar(
        graphs=graphs,
        dtype=dtype,
        batch=batch,
        num_cameras=num_cameras,
        cameras=tuple(cameras),
        image=image_contract(image_hw),
        voxel_grid={
            "lower_m": list(OCC3D_GRID.lower_m),
            "voxel_size_m": OCC3D_GRID.voxel_size_m,
            "shape": list(OCC3D_GRID.shape),
            "time_s": 0.0,
            "order": "x y z",
        },
        classes={
            "occ3d_names": list(OCC3D_CLASS_NAMES),
            "free_id": OCC3D_FREE_ID,
            "train_names": list(TRAIN_CLASS_NAMES),
            "train_to_occ3d": [int(v) for v in module.train_to_occ3d.tolist()],
        },
        semantics="rendering_mlp" if uses_rendering_semantics(module) else "decoder_head",
        occ_threshold=float(module.hparams.occ_threshold),
        model={
            "network": asdict(module.network_config),
            "feature_stride": stride,
            "supervision_mode": module.hparams.supervision_mode,
            "eval_protocol": module.hparams.eval_protocol,
            "voxel_chunk_size": int(voxel_chunk_size or module.hparams.eval_chunk_size),
        },
        checkpoint={
            "path": str(checkpoint) if checkpoint is not None else None,
            "sha256": file_sha256(checkpoint) if checkpoint is not None else None,
        },
        config=[str(c) for c in config_files],
        opset=opset,
        versions=_versions(),
    )
    sidecar.write(out_dir)
    return sidecar


def image_contract(image_hw: tuple[int, int]) -> dict[str, Any]:
    """The sidecar's ``image`` entry: what the encoder's ``images`` input holds."""
    return {
        "height_px": int(image_hw[0]),
        "width_px": int(image_hw[1]),
        "channels": "rgb",
        "scale": 1.0 / 255.0,
        "mean": list(IMAGENET_MEAN),
        "std": list(IMAGENET_STD),
        "resize": "cover: scale = max(W/w, H/h), area interpolation; crop horizontally centred, "
        "bottom rows kept (queryocc_pl.data.image_transform.ResizeCrop); intrinsics scaled and "
        "shifted with it",
        "layout": "b n_cams 3 H W",
    }


def _example_queries(batch: int) -> Tensor:
    """Decoder queries (x, y, z m, t s), float32 in every export (module docstring)."""
    generator = torch.Generator().manual_seed(1)
    return torch.randn(batch, _EXAMPLE_QUERIES, 4, generator=generator) * 20.0


def _versions() -> dict[str, str]:
    import onnxscript

    return {
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "onnxscript": onnxscript.__version__,
    }
