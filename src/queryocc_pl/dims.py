"""The one vocabulary of tensor dimensions used in the package's jaxtyping shape strings.

Every named dimension in a ``Float[Tensor, "..."]`` (or ``Int``, ``Bool``, ``UInt8`` ...)
annotation under ``queryocc_pl`` is one of the names below, with this meaning and no other;
the test ``tests/test_dims.py`` parses the package and fails on a name that is not listed.
Under the test suite's jaxtyping import hook a name binds one size per call, so two arguments
that share a name must agree (``_k`` documents a dimension without binding it).

============  ===================================================================================
name          meaning
============  ===================================================================================
``b``         batch: samples (keyframes) of a batch
``n_cams``    cameras of a sample
``imgs``      images of a batch flattened, ``b * n_cams``
``H W``       network input image height, width (pixels), where ``h w`` is a feature map of it
``h w``       a 2-D map's height, width in its own cells: an image feature map (the depth
              stride's grid), a depth target, or a pseudo-labeller's label / depth image
``hi wi``     a pseudo-labelling model's resized input (pixels)
``ho wo``     a pseudo-labelling model's requested output (pixels)
``hp wp``     a vision foundation model's patch grid
``c``         feature channels
``d``         depth bins of the lift (the frustum's points per pixel)
``f``         VFM feature width (the distilled vision-foundation-model features)
``n_classes`` semantic classes
``pix``       pixels flattened (of the feature maps, or sampled pixels)
``p``         points: lidar or pseudo-label points, frustum points of a batch sample, projected
              points
``sel``       a selection: indices or values of a subset of points
``hit``       image pixels hit by at least one projected point
``det``       detections of an open-vocabulary detector
``q``         queries (4-D spatio-temporal query points)
``s``         BEV sampling points of a query (the decoder)
``x y z``     voxel (or BEV) grid cells along ego x, y, z
``cells``     BEV cells of a batch flattened, ``b * x * y``
``side``      cells along one axis of the BEV grid
``kernels``   dynamic-convolution kernels
``t``         deformable-attention tokens: the flattened cells of every pyramid level
``hw``        cells of one pyramid level, row-major
``heads``     attention heads
``levels``    pyramid levels
``points``    deformable-attention sampling points per head and level
``scalars``   scalars into a Fourier encoding
``enc``       width of a Fourier encoding, ``scalars * (2 * n_bands + 1)``
``k``         ray origins (RayIoU)
``r``         rays per origin (RayIoU)
``rays``      rays flattened (origins x directions of one ray cast)
``g``         occupancy grids walked in one ray cast
``rend``      camera rays rendered per sample (the rendering supervision)
``samp``      samples along a rendered (or, for the depth figures, marched) ray
``drays``     rays of the depth figures per sample (the input frame's lidar or pseudo points)
``fine``      importance samples along a rendered ray
``cols``      columns of a confusion matrix with a "no prediction" column (classes + 1)
``xf yf zf``  cells of a finer voxel grid along ego x, y, z (the viewer's continuous field)
``v``         vertices of a mesh
``tri``       triangles of a mesh
``*batch``    any leading dimensions (broadcast with ``*#batch``)
============  ===================================================================================

Fixed sizes are written as numbers (``3``, ``4 4``, ``18``). Frames and units are in argument
names (``points_ego``, ``depth_m``), not in dimension names.
"""

from __future__ import annotations

from typing import Final

#: Every named dimension allowed in a shape string (variadic ``*`` and broadcast ``#`` stripped).
DIMENSIONS: Final[frozenset[str]] = frozenset(
    {
        "b",
        "n_cams",
        "imgs",
        "H",
        "W",
        "h",
        "w",
        "hi",
        "wi",
        "ho",
        "wo",
        "hp",
        "wp",
        "c",
        "d",
        "f",
        "n_classes",
        "pix",
        "p",
        "sel",
        "hit",
        "det",
        "q",
        "s",
        "x",
        "y",
        "z",
        "cells",
        "side",
        "kernels",
        "t",
        "hw",
        "heads",
        "levels",
        "points",
        "scalars",
        "enc",
        "k",
        "r",
        "rend",
        "samp",
        "drays",
        "fine",
        "cols",
        "xf",
        "yf",
        "zf",
        "v",
        "tri",
        "rays",
        "g",
        "batch",
    }
)
