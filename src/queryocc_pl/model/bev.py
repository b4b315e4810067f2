"""BEV processing H (paper sec. 3.1): ResBlocks with dynamic convolutions and deformable attention.

Layout: stem (3x3 conv, GroupNorm, SiLU; it also rescales the splat's unnormalised sums) ->
``n_resblocks // 2`` full-resolution ResBlocks -> the deformable-attention pyramid
(:class:`DeformablePyramid`, strides 2/4/8) -> the remaining ResBlocks -> GroupNorm. Each
ResBlock is pre-activation: ``x + DynConv(SiLU(GN(Conv3x3(SiLU(GN(x))))))``, the dynamic
convolution adapting to the local contraction scale (:mod:`queryocc_pl.model.dynamic_conv`).
Everything is GroupNorm/LayerNorm (per sample), convolutional or grid_sample based: no host
syncs, and channels-last / bf16 autocast friendly.
"""

from __future__ import annotations

from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.model.config import BEVConfig
from queryocc_pl.model.deformable_attention import DeformablePyramid
from queryocc_pl.model.dynamic_conv import DynamicConv
from queryocc_pl.model.encoder import group_norm
from queryocc_pl.model.splat import BEVGridSpec


class ResBlock(nn.Module):
    """Pre-activation residual block whose second convolution is a :class:`DynamicConv`."""

    def __init__(self, channels: int, grid: BEVGridSpec, n_kernels: int) -> None:
        super().__init__()
        self.norm1 = group_norm(channels)
        self.conv = nn.Conv2d(channels, channels, 3, padding=1)
        self.norm2 = group_norm(channels)
        self.dynamic = DynamicConv(channels, grid, n_kernels)
        self.act = nn.SiLU()

    def forward(self, x: Float[Tensor, "b c x y"]) -> Float[Tensor, "b c x y"]:
        h = self.conv(self.act(self.norm1(x)))
        return x + self.dynamic(self.act(self.norm2(h)))


class BEVProcessor(nn.Module):
    """H: from the splatted BEV G to the processed BEV Z, same shape ``(b, c, X, Y)``."""

    def __init__(self, config: BEVConfig, channels: int, grid: BEVGridSpec) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False), group_norm(channels), nn.SiLU()
        )
        n_pre = config.n_resblocks // 2
        self.blocks_pre = nn.Sequential(
            *(ResBlock(channels, grid, config.dynamic_kernels) for _ in range(n_pre))
        )
        self.attention: DeformablePyramid | None = None
        if config.n_deformable_layers > 0:
            self.attention = DeformablePyramid(
                channels,
                tuple(config.attention_strides),
                config.n_deformable_layers,
                config.n_heads,
                config.n_points,
                config.ffn_ratio,
            )
        self.blocks_post = nn.Sequential(
            *(
                ResBlock(channels, grid, config.dynamic_kernels)
                for _ in range(config.n_resblocks - n_pre)
            )
        )
        self.norm_out = group_norm(channels)

    def forward(self, lifted: Float[Tensor, "b c x y"]) -> Float[Tensor, "b c x y"]:
        x = self.blocks_pre(self.stem(lifted))
        if self.attention is not None:
            x = self.attention(x)
        return self.norm_out(self.blocks_post(x))
