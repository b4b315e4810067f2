"""Query decoder: cell convention, bounded inputs, time, heads and chunking."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch
from torch import Tensor

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import DecoderConfig
from queryocc_pl.model.decoder import QueryDecoder, sample_bev
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.splat import BEVGridSpec
from queryocc_pl.supervision.model_outputs import QueryOutputs


def _heads(out: QueryOutputs) -> dict[str, Tensor]:
    """The fields of ``out`` that hold a tensor, by name."""
    values = {f.name: getattr(out, f.name) for f in dataclasses.fields(out)}
    return {name: value for name, value in values.items() if value is not None}


def _make_decoder(vfm_dim: int = 0, contraction: bool = True) -> QueryDecoder:
    torch.manual_seed(0)
    grid = BEVGridSpec(grid_size=16, contraction=contraction)
    config = DecoderConfig(n_offsets=3, n_refine_blocks=1, fourier_bands=4, vfm_dim=vfm_dim)
    return QueryDecoder(config, channels=8, grid=grid, z_range_m=(-2.0, 8.0))


def test_sample_bev_reads_cell_centres_exactly() -> None:
    bev = torch.zeros(1, 1, 4, 4)
    bev[0, 0, 1, 3] = 7.0  # ego-x cell 1, ego-y cell 3
    centres = BEVGridSpec(grid_size=4).cell_centres_unit()
    u = torch.tensor([[[[centres[1], centres[3]]], [[centres[3], centres[1]]]]])  # (1, 2, 1, 2)
    out = sample_bev(bev, u)
    assert out.shape == (1, 2, 1, 1)
    assert out.flatten().tolist() == [7.0, 0.0]
    # Half-way between cells (1, 3) and (2, 3) along x reads half the value.
    mid = torch.tensor([[[[0.5 * (centres[1] + centres[2]), centres[3]]]]])
    assert sample_bev(bev, mid).item() == 3.5


def test_far_queries_are_finite_and_read_the_border() -> None:
    decoder = _make_decoder(vfm_dim=5)
    bev = torch.randn(2, 8, 16, 16)
    queries = torch.tensor([[1e4, 1e4, 1e4, 1e4], [-1e4, -1e4, -1e4, -1e4], [0.0, 0.0, 0.0, 0.0]])
    out = decoder(bev, queries.expand(2, 3, 4))
    assert out.occ_logit.shape == (2, 3)
    assert out.sem_logits.shape == (2, 3, 15)
    assert out.vfm.shape == (2, 3, 5)
    assert all(bool(v.isfinite().all()) for v in _heads(out).values())
    coords = decoder.query_code_inputs(queries[None])
    assert coords.abs().max().item() < 1.0
    linear = _make_decoder(contraction=False)
    assert bool(linear(bev, queries.expand(2, 3, 4)).occ_logit.isfinite().all())


def test_time_changes_the_output() -> None:
    decoder = _make_decoder()
    bev = torch.randn(1, 8, 16, 16)
    q0 = torch.tensor([[[5.0, -3.0, 1.0, 0.0]]])
    q1 = q0.clone()
    q1[..., 3] = 0.5
    a, b = decoder(bev, q0), decoder(bev, q1)
    assert (a.occ_logit - b.occ_logit).abs().item() > 1e-6
    assert (a.sem_logits - b.sem_logits).abs().max().item() > 1e-6


def test_chunked_decode_equals_unchunked(
    make_tiny_config: Callable, make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    network = QueryOccNetwork(make_tiny_config()).eval()
    rig = make_rig(batch=2, cameras=2)
    queries = make_queries(batch=2, n=103)
    with torch.no_grad():
        scene = network.encode_scene(CameraRig(**rig))
        full = network.decode(scene, queries)
        chunked = network.decode(scene, queries, chunk_size=10)
        full_features = network.decode(scene, queries, with_features=True)
        chunked_features = network.decode(scene, queries, chunk_size=10, with_features=True)
    assert set(_heads(full)) == {"occ_logit", "sem_logits", "vfm"}
    assert set(_heads(chunked)) == {"occ_logit", "sem_logits", "vfm"}
    for key, value in _heads(full).items():
        assert value.shape == getattr(chunked, key).shape
        assert torch.allclose(value, getattr(chunked, key), atol=1e-6)
    assert set(_heads(chunked_features)) == {"occ_logit", "sem_logits", "vfm", "features"}
    for key, value in _heads(full_features).items():
        assert torch.allclose(value, getattr(chunked_features, key), atol=1e-6)
    assert isinstance(scene, SceneEncoding)
