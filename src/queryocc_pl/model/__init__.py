"""The QueryOcc network: image encoder, lift-contract-splat, BEV processing, query decoder."""

from queryocc_pl.model.bev import BEVProcessor, ResBlock
from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
    load_network_config,
)
from queryocc_pl.model.decoder import QueryDecoder
from queryocc_pl.model.deformable_attention import (
    DeformablePyramid,
    MultiScaleDeformableAttention,
    ms_deform_attn_sample,
)
from queryocc_pl.model.dynamic_conv import DynamicConv
from queryocc_pl.model.encoder import ImageEncoder
from queryocc_pl.model.lift_contract_splat import LiftContractSplat, make_depth_bins
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.point_encoding import FourierFeatures, PointEncoding
from queryocc_pl.model.splat import BEVGridSpec, splat_fast, splat_reference, splat_to_grid

__all__ = [
    "BEVConfig",
    "BEVGridSpec",
    "BEVProcessor",
    "DecoderConfig",
    "DeformablePyramid",
    "DynamicConv",
    "EncoderConfig",
    "FourierFeatures",
    "ImageEncoder",
    "LCSConfig",
    "LiftContractSplat",
    "MultiScaleDeformableAttention",
    "NetworkConfig",
    "PointEncoding",
    "QueryDecoder",
    "QueryOccNetwork",
    "ResBlock",
    "SceneEncoding",
    "load_network_config",
    "make_depth_bins",
    "ms_deform_attn_sample",
    "splat_fast",
    "splat_reference",
    "splat_to_grid",
]
