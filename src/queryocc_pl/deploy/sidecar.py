"""The JSON sidecar of an exported model (``deploy.json``): everything a runtime may not guess.

Plain Python and the standard library (no torch, no NumPy): the torch-free runtime
(:mod:`queryocc_pl.deploy.runtime`) reads it, :mod:`queryocc_pl.deploy.export` writes it.

Fields (schema :data:`SCHEMA`):

* ``graphs``: per graph (``encoder``, ``decoder``, ``voxels``) its file, the file's sha256 and
  its inputs and outputs, each ``{name, shape, dtype}`` with a dynamic axis written as its name
  (a string) and a fixed one as its size;
* ``dtype``: ``float32`` or ``float16``: the floating inputs' and outputs' type;
* ``batch`` / ``num_cameras``: the fixed sizes, or ``null`` where the axis is dynamic;
* ``cameras``: the camera order of the rig (the dataset's channel names, in input order);
* ``image``: the network input (``height_px``, ``width_px``), the resize (cover, crop horizontally
  centred keeping the bottom: :class:`queryocc_pl.data.image_transform.ResizeCrop`), ``rgb``
  channel order, scaled to 0..1 then ``(x - mean) / std`` per channel;
* ``voxel_grid``: ``lower_m``, ``voxel_size_m``, ``shape`` (x, y, z) and ``time_s`` of the queries
  the voxel graph answers, the raster order ``[x, y, z]``;
* ``classes``: the Occ3D names (ids 0..17, ``free_id``), the trained class names and the map
  ``train_to_occ3d``; ``semantics``: ``decoder_head`` or ``rendering_mlp`` (where ``sem_logits``
  comes from);
* ``occ_threshold``: the occupancy probability above which a voxel is occupied (baked into the
  voxel graph's ``labels``);
* ``model``: the network config (``NetworkConfig`` as a mapping) and the module's evaluation
  settings; ``checkpoint``: its path and sha256; ``config``: the config files given;
* ``opset`` and ``versions`` (torch, onnx, onnxscript at export time).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.errors import InputFileError, InputFileMissingError

#: the sidecar's file name inside an export folder, and its schema tag
SIDECAR_NAME: Final[str] = "deploy.json"
SCHEMA: Final[str] = "queryocc-deploy/1"
#: floating dtypes an export may have
DTYPES: Final[tuple[str, ...]] = ("float32", "float16")
#: the graphs of an export, by role
GRAPH_ROLES: Final[tuple[str, ...]] = ("encoder", "decoder", "voxels")


class SidecarError(InputFileError):
    """A ``deploy.json`` that is missing a key or holds a value of the wrong kind."""


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output: ``shape`` entries are sizes (int) or dynamic axis names (str).

    ``dtype`` is a NumPy dtype name (``float32``, ``float16``, ``uint8``).
    """

    name: str
    shape: tuple[int | str, ...]
    dtype: str

    @property
    def dynamic_axes(self) -> dict[int, str]:
        """Axis index -> name of the dynamic axes."""
        return {i: d for i, d in enumerate(self.shape) if isinstance(d, str)}


@dataclass(frozen=True)
class GraphSpec:
    """One ONNX file of the export."""

    file: str
    sha256: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]


@dataclass(frozen=True)
class DeploySidecar:
    """The contents of ``deploy.json`` (module docstring)."""

    graphs: dict[str, GraphSpec]
    dtype: str
    batch: int | None
    num_cameras: int | None
    cameras: tuple[str, ...]
    image: dict[str, Any]
    voxel_grid: dict[str, Any]
    classes: dict[str, Any]
    semantics: str
    occ_threshold: float
    model: dict[str, Any]
    checkpoint: dict[str, Any]
    config: list[str]
    opset: int
    versions: dict[str, str] = field(default_factory=dict)
    schema: str = SCHEMA

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    def write(self, folder: Path) -> Path:
        """Write ``folder/deploy.json`` atomically; its path."""
        return atomic_write_text(Path(folder) / SIDECAR_NAME, self.to_json() + "\n")

    @classmethod
    def read(cls, folder: Path) -> DeploySidecar:
        """The sidecar of an export folder.

        Raises:
            InputFileMissingError: the folder or its ``deploy.json`` is missing.
            SidecarError: not JSON, another schema, or a key missing / of the wrong kind (named).
        """
        path = Path(folder) / SIDECAR_NAME
        if not path.is_file():
            where = "no such folder" if not Path(folder).is_dir() else f"no {SIDECAR_NAME} in it"
            raise InputFileMissingError(
                f"--model {folder}: not an export folder of queryocc-export ({where})"
            )
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise SidecarError(f"{path}: not a readable JSON file ({err})") from None
        return cls.from_mapping(data, path)

    @classmethod
    def from_mapping(cls, data: Any, path: Path | str = SIDECAR_NAME) -> DeploySidecar:
        """Build and check the sidecar from its JSON mapping; errors name ``path`` and the key."""
        if not isinstance(data, dict):
            raise SidecarError(f"{path}: expected a JSON object, got {type(data).__name__}")
        if data.get("schema") != SCHEMA:
            raise SidecarError(f"{path}: schema {data.get('schema')!r}, expected {SCHEMA!r}")
        missing = [key for key in cls.__dataclass_fields__ if key not in data]
        if missing:
            raise SidecarError(f"{path}: missing key(s) {missing}")
        if data["dtype"] not in DTYPES:
            raise SidecarError(f"{path}: dtype {data['dtype']!r}, expected one of {DTYPES}")
        graphs = data["graphs"]
        if not isinstance(graphs, dict) or sorted(graphs) != sorted(GRAPH_ROLES):
            raise SidecarError(f"{path}: graphs must be an object with keys {list(GRAPH_ROLES)}")
        try:
            specs = {role: _graph(graphs[role]) for role in GRAPH_ROLES}
        except (KeyError, TypeError, ValueError) as err:
            raise SidecarError(f"{path}: graphs: malformed entry ({err})") from None
        values = {key: data[key] for key in cls.__dataclass_fields__}
        values.update(graphs=specs, cameras=tuple(data["cameras"]))
        sidecar = cls(**values)
        for key in ("height_px", "width_px", "mean", "std"):
            if key not in sidecar.image:
                raise SidecarError(f"{path}: image.{key} is missing")
        for key in ("lower_m", "voxel_size_m", "shape"):
            if key not in sidecar.voxel_grid:
                raise SidecarError(f"{path}: voxel_grid.{key} is missing")
        return sidecar

    def input_spec(self, role: str, name: str) -> TensorSpec:
        """The spec of input ``name`` of graph ``role``."""
        return next(spec for spec in self.graphs[role].inputs if spec.name == name)


def _graph(entry: dict[str, Any]) -> GraphSpec:
    def specs(items: list[dict[str, Any]]) -> tuple[TensorSpec, ...]:
        return tuple(TensorSpec(i["name"], tuple(i["shape"]), str(i["dtype"])) for i in items)

    return GraphSpec(
        str(entry["file"]), str(entry["sha256"]), specs(entry["inputs"]), specs(entry["outputs"])
    )
