"""Typed configs of the QueryOcc network, with the paper's values as defaults.

Every field is a plain typed value so that jsonargparse / LightningCLI can parse them from a
``configs/model/*.yaml`` file. The YAML is a LightningCLI ``model:`` block::

    class_path: queryocc_pl.model.lightning_module.QueryOccModule
    init_args:
      network:
        hidden_dim: 160
        encoder: {backbone: resnet18, pretrained: false}
        lcs: {...}
        bev: {...}
        decoder: {...}

and :func:`load_network_config` reads ``init_args.network`` into a :class:`NetworkConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import yaml

from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry.strides import FEATURE_STRIDES

#: The depth-bin layouts of :attr:`LCSConfig.depth_bins`.
DEPTH_BIN_LAYOUTS: Final[tuple[str, ...]] = ("log_linear", "uniform")


@dataclass
class EncoderConfig:
    """Image encoder E: a timm backbone fused to one stride-16 (or 8) map plus a calibration MLP.

    Attributes:
        backbone: timm model name, optionally with a pretrained tag
            (``convnext_base.dinov3_lvd1689m``, ``resnet50.a1_in1k``).
        pretrained: ``False`` (random init), ``True`` (timm weights of ``backbone``), or a timm
            tag / full ``name.tag`` whose weights to load; timm needs the user's hub cache.
        pretrained_file: local checkpoint (timm state dict of the full model) to load instead;
            a missing file raises ``FileNotFoundError``.
        out_indices: backbone stages to fuse; ``None`` takes every stage of stride 8, 16 and 32.
        calib_hidden_dim: width of the camera-calibration MLP.
        skip_padded_cameras: run the backbone only on real cameras, so padded cameras cannot
            touch BatchNorm statistics in training (costs one host sync per forward).
        feature_stride: input pixels per feature cell: 16 (the paper) or 8, four times the
            frustum points for small CPU inputs (the data's ``supervision.depth_stride`` must
            match).
        allow_random_init: opt-in for training the backbone from random init at a learning rate
            meant for pretrained weights (``encoder_lr <= 1e-5``); ``queryocc-cli`` refuses that
            combination otherwise (:mod:`queryocc_pl.model.pretrained`).
        zero_init_last: keep timm's zero init of the last norm in each residual block when
            training from scratch (off by default: with it, the rest of each block gets no
            gradient on the first step).
    """

    backbone: str = "convnext_base.dinov3_lvd1689m"
    pretrained: bool | str = False
    pretrained_file: str | None = None
    out_indices: tuple[int, ...] | None = None
    calib_hidden_dim: int = 64
    skip_padded_cameras: bool = True
    allow_random_init: bool = False
    zero_init_last: bool = False
    feature_stride: int = 16


@dataclass
class LCSConfig:
    """Lift-contract-splat G. Each ablation row of the paper's LCS table is a switch here.

    Attributes:
        depth_bins: ``"log_linear"`` (paper eq. 1 plus an infinity bin) or ``"uniform"`` (LSS).
        n_depth_bins: number of categorical depth bins (including the infinity bin).
        d_min_m: first bin centre.
        d_near_m, d_far_m, alpha, infinity_m: log-linear bin parameters (paper: 40, 100, 0.3, 180).
        d_max_m: last bin centre of the uniform layout.
        contraction: contract x, y (paper eq. 2) before splatting; off = linear map of
            ``±range_m`` to the grid, farther points handled by ``out_of_range``.
        k_hr_m, beta: contraction parameters (paper: 40 m, 0.8).
        range_m: half extent covered by the grid when ``contraction`` is off.
        out_of_range: points beyond the linear grid are ``clamp`` ed into its border cells (the
            paper's long-range row without contraction) or ``drop`` ped (the original LSS and the
            paper's short-range rows); the contracted grid has no such points.
        grid_size: BEV cells along x and along y (paper: 625 => 0.16 m cells inside ±40 m).
        z_range_m: points with ego z outside ``[lo, hi)`` are dropped before splatting.
        point_encoding: apply the learned point encoding P; off = LSS's raw ``p_d * eps``.
        point_mlp_hidden_dim: hidden width of P's MLP; 0 means the network's hidden dim.
        fourier_bands, fourier_min_freq, fourier_max_freq: Fourier features of P's scalar inputs.
    """

    depth_bins: Literal["log_linear", "uniform"] = "log_linear"
    n_depth_bins: int = 64
    d_min_m: float = 1.0
    d_near_m: float = 40.0
    d_far_m: float = 100.0
    alpha: float = 0.3
    infinity_m: float = 180.0
    d_max_m: float = 45.0
    contraction: bool = True
    k_hr_m: float = 40.0
    beta: float = 0.8
    range_m: float = 40.0
    out_of_range: Literal["clamp", "drop"] = "clamp"
    grid_size: int = 625
    z_range_m: tuple[float, float] = (-2.0, 8.0)
    point_encoding: bool = True
    point_mlp_hidden_dim: int = 0
    fourier_bands: int = 16
    fourier_min_freq: float = 1.0
    fourier_max_freq: float = 10.0

    def __post_init__(self) -> None:
        # The one check of the depth-bin parameters: make_depth_bins relies on it.
        if self.depth_bins not in DEPTH_BIN_LAYOUTS:
            raise ConfigError(
                f"network.lcs.depth_bins must be 'log_linear' or 'uniform', got {self.depth_bins!r}"
            )
        min_bins = 4 if self.depth_bins == "log_linear" else 2
        if self.n_depth_bins < min_bins:
            raise ConfigError(
                f"network.lcs.n_depth_bins must be >= {min_bins} for {self.depth_bins} bins, "
                f"got {self.n_depth_bins}"
            )
        if self.depth_bins == "uniform":
            if not 0.0 < self.d_min_m < self.d_max_m:
                raise ConfigError(
                    "network.lcs needs 0 < d_min_m < d_max_m for uniform bins, got "
                    f"{self.d_min_m}, {self.d_max_m}"
                )
            return
        if not 0.0 < self.d_min_m < self.d_near_m < self.d_far_m < self.infinity_m:
            raise ConfigError(
                "network.lcs needs 0 < d_min_m < d_near_m < d_far_m < infinity_m, got "
                f"{self.d_min_m}, {self.d_near_m}, {self.d_far_m}, {self.infinity_m}"
            )
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"network.lcs.alpha must lie in [0, 1], got {self.alpha}")


@dataclass
class BEVConfig:
    """BEV processing H: ResBlocks with dynamic convolutions and deformable attention.

    Attributes:
        n_resblocks: residual blocks at full BEV resolution, half before and half after the
            attention stack (paper: 10).
        n_deformable_layers: pre-norm multi-scale deformable-attention layers (paper: 4).
        attention_strides: BEV strides of the pyramid levels the attention runs on.
        n_heads, n_points: deformable attention heads and sampling points per head and level.
        ffn_ratio: hidden width of the attention FFN relative to the hidden dim.
        dynamic_kernels: depthwise kernels mixed per cell by the contraction-scale MLP
            (0 = a plain depthwise 3x3 convolution).
    """

    n_resblocks: int = 10
    n_deformable_layers: int = 4
    attention_strides: tuple[int, ...] = (2, 4, 8)
    n_heads: int = 8
    n_points: int = 4
    ffn_ratio: float = 2.0
    dynamic_kernels: int = 4


@dataclass
class DecoderConfig:
    """Query decoder D.

    Attributes:
        n_offsets: K extra BEV samples around each query at predicted offsets.
        max_offset_cells: offsets are ``tanh``-bounded to this many BEV cells.
        n_refine_blocks: shallow residual MLP refinement blocks.
        fourier_bands, fourier_min_freq, fourier_max_freq: Fourier features of the query code.
        time_scale_s: the query time is contracted with this scale (bounded code for any t).
        vfm_dim: width of the VFM distillation head; 0 disables it.
        n_classes: semantic classes (15 trained classes).
    """

    n_offsets: int = 4
    max_offset_cells: float = 4.0
    n_refine_blocks: int = 2
    fourier_bands: int = 16
    fourier_min_freq: float = 1.0
    fourier_max_freq: float = 10.0
    time_scale_s: float = 1.5
    vfm_dim: int = 0
    n_classes: int = 15


@dataclass
class NetworkConfig:
    """The whole network; ``hidden_dim`` is the width used throughout (paper: 160)."""

    hidden_dim: int = 160
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    lcs: LCSConfig = field(default_factory=LCSConfig)
    bev: BEVConfig = field(default_factory=BEVConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def __post_init__(self) -> None:
        if self.hidden_dim <= 0:
            raise ConfigError(f"network.hidden_dim must be positive, got {self.hidden_dim}")
        if self.lcs.out_of_range not in ("clamp", "drop"):
            raise ConfigError(
                f"network.lcs.out_of_range must be 'clamp' or 'drop', got {self.lcs.out_of_range!r}"
            )
        if self.lcs.grid_size < 8:
            raise ConfigError(f"network.lcs.grid_size must be >= 8, got {self.lcs.grid_size}")
        if self.encoder.feature_stride not in FEATURE_STRIDES:
            raise ConfigError(
                f"network.encoder.feature_stride must be one of {FEATURE_STRIDES}, got "
                f"{self.encoder.feature_stride}"
            )
        if self.bev.n_deformable_layers > 0 and self.hidden_dim % self.bev.n_heads != 0:
            raise ConfigError(
                f"network.hidden_dim ({self.hidden_dim}) must be divisible by "
                f"network.bev.n_heads ({self.bev.n_heads})"
            )


def load_network_config(path: str | Path) -> NetworkConfig:
    """Read ``init_args.network`` of a LightningCLI ``model:`` YAML into a :class:`NetworkConfig`.

    Parsing goes through jsonargparse, the parser LightningCLI uses, so a file accepted here is
    accepted by ``--model <file>`` too. Unknown or ill-typed keys raise ``ValueError`` naming the
    file and the key.
    """
    from jsonargparse import ArgumentParser

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"network config file not found: {path}")
    with path.open() as stream:
        document: Any = yaml.safe_load(stream)
    try:
        network = document["init_args"]["network"]
    except (KeyError, TypeError) as err:
        raise ConfigError(
            f"{path}: expected a LightningCLI model block with 'init_args: network: ...'"
        ) from err
    if network is None:
        network = {}
    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--network", type=NetworkConfig)
    try:
        namespace = parser.parse_object({"network": network})
        # ``instantiate`` replaced ``instantiate_classes`` in jsonargparse 4.49.
        instantiate = getattr(parser, "instantiate", None) or parser.instantiate_classes
        return instantiate(namespace).network
    except Exception as err:  # jsonargparse raises its own ArgumentError subclasses
        raise ConfigError(f"{path}: invalid 'init_args.network': {err}") from err
