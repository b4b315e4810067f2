"""Rendering supervision: compositing against a plain per-ray loop, importance sampling, the
loss, gradients through the whole network, and the switch."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from queryocc_pl.data.batch import QueryOccBatch
from queryocc_pl.model.lightning_module import QueryOccModule
from queryocc_pl.model.rendering import (
    RayRenderer,
    RenderingConfig,
    composite_weights,
    importance_depths,
    log_spaced_depths,
)
from queryocc_pl.supervision.model_outputs import QueryOutputs, RenderedRays
from queryocc_pl.supervision.rendering_loss import RenderingLoss

WALL_X_M = 12.0


def _wall_decoder(channels: int = 5):
    """An analytic field: occupied beyond x = 12 m (soft edge), features = (x, y, z, t, 1)."""

    def decode(queries: torch.Tensor) -> QueryOutputs:
        x = queries[..., 0]
        feats = torch.cat([queries, torch.ones_like(x)[..., None]], dim=-1)[..., :channels]
        return QueryOutputs(
            occ_logit=4.0 * (x - WALL_X_M),
            sem_logits=torch.zeros(*x.shape, 15),  # not rendered: the MLP reads the features
            vfm=feats[..., :2] * 2.0,
            features=feats,
        )

    return decode


def _rays(n: int = 7, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    origins = torch.randn(n, 3, generator=g) * torch.tensor([1.0, 1.0, 0.2]) + torch.tensor(
        [0.0, 0.0, 1.6]
    )
    direction = torch.randn(n, 3, generator=g) * 0.2 + torch.tensor([1.0, 0.0, 0.0])
    direction = direction / direction.norm(dim=-1, keepdim=True)
    times = torch.rand(n, 1, generator=g) - 0.5
    depth = torch.full((n, 1), WALL_X_M)
    return torch.cat([origins, direction, times, depth], dim=-1)[None]  # (1, n, 8)


def _loop_render(decode, ray: torch.Tensor, depths: list[float], far_m: float):
    """The supplement's equation one sample at a time."""
    transmittance = 1.0
    feature = None
    depth = 0.0
    for d in depths:
        point = ray[:3] + d * ray[3:6]
        out = decode(torch.cat([point, ray[6:7]])[None, None])
        o = float(torch.sigmoid(out.occ_logit).item())
        f = out.features[0, 0]
        feature = transmittance * o * f if feature is None else feature + transmittance * o * f
        depth += transmittance * o * d
        transmittance *= 1.0 - o
    return feature, depth + transmittance * far_m, 1.0 - transmittance


def test_composite_weights_match_a_loop() -> None:
    opacity = torch.rand(4, 9, generator=torch.Generator().manual_seed(3))
    weights = composite_weights(opacity)
    for r in range(4):
        transmittance = 1.0
        for i in range(9):
            assert weights[r, i].item() == pytest.approx(transmittance * opacity[r, i].item())
            transmittance *= 1.0 - opacity[r, i].item()
        assert weights[r].sum().item() == pytest.approx(1.0 - transmittance)


def test_rendered_features_and_depth_match_a_per_ray_loop() -> None:
    config = RenderingConfig(coarse_samples=24, importance_samples=0, near_m=0.5, far_m=60.0)
    renderer = RayRenderer(config, channels=5)
    decode = _wall_decoder()
    rays = _rays()
    rendered = renderer(decode, rays)
    depths = log_spaced_depths(0.5, 60.0, 24).tolist()
    features = (rendered.weights[..., None] * decode_features(decode, rays, rendered)).sum(-2)
    for r in range(rays.shape[1]):
        feature, depth, opacity = _loop_render(decode, rays[0, r], depths, 60.0)
        torch.testing.assert_close(features[0, r], feature, rtol=1e-5, atol=1e-5)
        assert rendered.depth_m[0, r].item() == pytest.approx(depth, rel=1e-5)
        assert rendered.opacity[0, r].item() == pytest.approx(opacity, rel=1e-5)
    # the rendered VFM is the composite of the decoder's VFM
    torch.testing.assert_close(rendered.vfm, features[..., :2] * 2.0, rtol=1e-5, atol=1e-5)
    assert rendered.sem_logits.shape == (1, rays.shape[1], 15)


def decode_features(decode, rays: torch.Tensor, rendered: RenderedRays) -> torch.Tensor:
    depths = rendered.depths_m
    points = rays[..., None, 0:3] + depths[..., None] * rays[..., None, 3:6]
    times = rays[..., None, 6:7].expand(*depths.shape, 1)
    queries = torch.cat([points, times], dim=-1).flatten(1, 2)  # (b, r * s, 4)
    return decode(queries).features.unflatten(1, depths.shape[1:])


def test_semantic_mlp_has_six_layers_of_64() -> None:
    renderer = RayRenderer(RenderingConfig(), channels=160)
    linears = [m for m in renderer.sem_mlp if isinstance(m, torch.nn.Linear)]
    assert len(linears) == 6
    assert [m.out_features for m in linears] == [64] * 5 + [15]


def test_importance_sampling_follows_the_weights_and_finds_the_wall() -> None:
    depths = torch.linspace(1.0, 11.0, 11)[None]
    weights = torch.zeros(1, 11)
    weights[0, 4] = weights[0, 5] = 1.0  # all mass on the intervals touching 5 m and 6 m
    fine = importance_depths(depths, weights, 400, torch.Generator().manual_seed(0))
    assert fine.min() >= 1.0
    assert fine.max() <= 11.0
    inside = ((fine >= 4.0) & (fine <= 7.0)).float().mean().item()
    assert inside > 0.99  # intervals [4,5], [5,6], [6,7] hold the density
    middle = ((fine >= 5.0) & (fine <= 6.0)).float().mean().item()
    assert middle == pytest.approx(0.5, abs=0.01)  # [5,6] has twice the mass of its neighbours

    renderer = RayRenderer(RenderingConfig(coarse_samples=16, importance_samples=32), channels=5)
    rays = _rays(n=5)
    rendered = renderer(_wall_decoder(), rays)
    along = rendered.depths_m[0]
    assert (along.diff(dim=-1) >= 0).all()  # sorted
    wall_m = (WALL_X_M - rays[0, :, 0]) / rays[0, :, 3]  # where each ray meets the wall
    near_wall = ((along > wall_m[:, None] / 1.5) & (along < wall_m[:, None] * 1.5)).sum(dim=-1)
    coarse = log_spaced_depths(0.5, 100.0, 16)
    coarse_near = ((coarse > wall_m[:, None] / 1.5) & (coarse < wall_m[:, None] * 1.5)).sum(-1)
    assert (near_wall - coarse_near >= 18).all()  # most of the 32 importance samples are there
    assert (rendered.depth_m[0] - wall_m).abs().max() < 1.5


def test_rendering_loss_masks_and_clamps() -> None:
    loss = RenderingLoss(class_weights="none", far_m=50.0)
    rendered = RenderedRays(
        depth_m=torch.tensor([[10.0, 50.0, 3.0]], requires_grad=True),
        opacity=torch.ones(1, 3),  # the loss reads depth and semantics only
        sem_logits=torch.zeros(1, 3, 15, requires_grad=True),
        weights=torch.ones(1, 3, 1),
        depths_m=torch.tensor([[[10.0], [50.0], [3.0]]]),
    )
    depth = torch.tensor([[20.0, 120.0, 0.0]])  # 120 m is beyond far: rendered 50 m is right
    sem = torch.tensor([[2, -1, -1]])
    out = loss(rendered, depth, sem)
    assert out.terms["render_depth"].item() == pytest.approx(1.0 * 0.25)  # mean(0.5, 0)
    assert out.present["render_sem"]
    assert not out.present["render_vfm"]
    out.total.backward()
    assert rendered.depth_m.grad[0, 2] == 0.0  # no target, no gradient


def _batch(make_rig, rays: torch.Tensor, q: int = 32) -> QueryOccBatch:
    rig = make_rig(batch=1, cameras=2, height=64, width=128)
    g = torch.Generator().manual_seed(4)
    r = rays.shape[1]
    return QueryOccBatch(
        **rig,
        depth=torch.zeros(1, 2, 4, 8),
        queries=torch.randn(1, q, 4, generator=g),
        occ=torch.randint(0, 2, (1, q), generator=g).float(),
        sem=torch.randint(-1, 15, (1, q), generator=g),
        dataset=["synthetic"],
        token=["t0"],
        render_rays=rays,
        render_sem=torch.randint(0, 15, (1, r), generator=g),
        render_vfm=torch.randn(1, r, 4, generator=g),
        render_vfm_mask=torch.ones(1, r, dtype=torch.bool),
    )


@pytest.mark.parametrize("mode", ["rendering", "query+rendering"])
def test_gradients_reach_the_image_encoder(make_tiny_config, make_rig, mode: str) -> None:
    torch.manual_seed(0)
    module = QueryOccModule(
        network=make_tiny_config(),
        supervision_mode=mode,
        rendering=RenderingConfig(coarse_samples=8, importance_samples=4),
    )
    batch = _batch(make_rig, _rays(n=16))
    result = module._loss(batch, module.encode(batch))
    assert result.finite
    assert result.present["render_depth"]
    assert result.present["render_sem"]
    assert result.present["render_vfm"]
    assert result.present["occ"] == (mode == "query+rendering")
    result.total.backward()
    encoder_grads = [p.grad for p in module.network.encoder.parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in encoder_grads)
    mlp_grad = module.renderer.sem_mlp[0].weight.grad
    assert mlp_grad is not None
    assert mlp_grad.abs().sum() > 0


def test_query_mode_has_no_renderer_and_rendering_needs_rays(make_tiny_config, make_rig) -> None:
    query = QueryOccModule(network=make_tiny_config())
    assert query.renderer is None
    assert not any("renderer" in k for k in query.state_dict())
    rendering = QueryOccModule(network=make_tiny_config(), supervision_mode="rendering")
    batch = _batch(make_rig, _rays(n=4))
    without = replace(
        batch, render_rays=None, render_sem=None, render_vfm=None, render_vfm_mask=None
    )
    with pytest.raises(ValueError, match=r"supervision\.render_rays"):
        rendering._loss(without, rendering.encode(without))


def test_rendering_mode_reads_semantics_through_its_mlp(make_tiny_config, make_rig) -> None:
    """``rendering`` trains no semantic head: its 3D semantics are the MLP on point features."""
    torch.manual_seed(1)
    module = QueryOccModule(network=make_tiny_config(), supervision_mode="rendering").eval()
    batch = _batch(make_rig, _rays(n=4))
    scene = module.encode(batch)
    queries = batch.queries[:, :20]
    prob, ids = module.field_outputs(scene, queries)
    out = module.network.decode(scene, queries, with_features=True)
    torch.testing.assert_close(prob, torch.sigmoid(out.occ_logit))
    assert torch.equal(ids, module.renderer.sem_mlp(out.features).argmax(dim=-1))
    both = QueryOccModule(network=make_tiny_config(), supervision_mode="query+rendering").eval()
    scene = both.encode(batch)
    head = both.network.decode(scene, queries).sem_logits.argmax(dim=-1)
    assert torch.equal(both.field_outputs(scene, queries)[1], head)  # the query-trained head
