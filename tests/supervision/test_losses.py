import pytest
import torch
import torch.nn.functional as F

from queryocc_pl.geometry import depth_to_bin, uniform_depth_bins
from queryocc_pl.supervision.class_weights import class_weights
from queryocc_pl.supervision.losses import QueryOccLoss
from queryocc_pl.supervision.model_outputs import QueryOutputs

B, Q, D, N, K, HF, WF = 2, 12, 4, 3, 8, 2, 3


def _make_outputs(seed: int = 0, with_vfm: bool = True) -> QueryOutputs:
    g = torch.Generator().manual_seed(seed)
    occ_logit = torch.randn(B, Q, generator=g).requires_grad_()
    sem_logits = torch.randn(B, Q, 15, generator=g).requires_grad_()
    vfm = torch.randn(B, Q, D, generator=g).requires_grad_() if with_vfm else None
    return QueryOutputs(occ_logit, sem_logits, vfm)


def _heads(outputs: QueryOutputs) -> list[torch.Tensor]:
    """The output tensors of ``outputs`` (the VFM head when there is one)."""
    heads = [outputs.occ_logit, outputs.sem_logits, outputs.vfm]
    return [head for head in heads if head is not None]


def _make_targets(seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    occ = (torch.arange(Q) >= Q // 2).float().expand(B, Q).clone()
    sem = torch.where(occ > 0, torch.randint(0, 15, (B, Q), generator=g), torch.full((B, Q), -1))
    sem[0, -1] = -1  # an unknown positive
    vfm_mask = occ > 0
    vfm_mask[1, -2:] = False
    depth = torch.rand(B, N, HF, WF, generator=g) * 40
    depth[:, :, 0, 0] = 0.0  # cells without target
    return {
        "occ": occ,
        "sem": sem,
        "vfm": torch.randn(B, Q, D, generator=g),
        "vfm_mask": vfm_mask,
        "depth_logits": torch.randn(B, N, K, HF, WF, generator=g).requires_grad_(),
        "depth_target_m": depth,
        "depth_bins_m": uniform_depth_bins(K, 2.0, 50.0),
        "camera_mask": torch.tensor([[True, True, True], [True, True, False]]),
    }


def _reference(
    outputs: QueryOutputs, t: dict[str, torch.Tensor], weights: torch.Tensor
) -> dict[str, float]:
    occ = F.binary_cross_entropy_with_logits(outputs.occ_logit, t["occ"]).item()
    sem = F.cross_entropy(
        outputs.sem_logits.reshape(-1, 15), t["sem"].reshape(-1), weight=weights, ignore_index=-1
    ).item()
    m = t["vfm_mask"]
    vfm = (outputs.vfm[m] - t["vfm"][m]).abs().mean().item()
    total, count = 0.0, 0
    for b in range(B):
        for n in range(N):
            if not t["camera_mask"][b, n]:
                continue
            for i in range(HF):
                for j in range(WF):
                    d = t["depth_target_m"][b, n, i, j]
                    if d > 0:
                        target = depth_to_bin(d.view(1), t["depth_bins_m"])
                        logits = t["depth_logits"][b, n, :, i, j].view(1, K)
                        total += F.cross_entropy(logits, target).item()
                        count += 1
    return {"occ": occ, "sem": sem, "vfm": vfm, "depth": total / count}


def test_all_terms_match_the_reference() -> None:
    loss = QueryOccLoss(class_weights="lidar")
    outputs, t = _make_outputs(), _make_targets()
    out = loss(outputs, **t)
    ref = _reference(outputs, t, class_weights("lidar"))
    lambdas = {"occ": 1.0, "sem": 0.5, "vfm": 0.5, "depth": 0.5}
    for name, value in ref.items():
        assert out.terms[name].item() == pytest.approx(lambdas[name] * value, rel=1e-5), name
        assert out.present[name]
    assert out.total.item() == pytest.approx(sum(lambdas[k] * v for k, v in ref.items()), rel=1e-5)
    assert out.finite
    assert out.per_sample.shape == (B,)
    assert not out.per_sample.requires_grad
    out.total.backward()
    assert all(v.grad is not None and v.grad.abs().sum() > 0 for v in _heads(outputs))


def test_absent_semantics_contribute_exactly_zero_and_a_zero_gradient() -> None:
    """Zero, not None: under DDP every parameter needs a gradient on every rank."""
    loss = QueryOccLoss()
    outputs, t = _make_outputs(), _make_targets()
    t["sem"] = torch.full((B, Q), -1)
    out = loss(outputs, **t)
    assert out.terms["sem"].item() == 0.0
    assert not out.present["sem"]
    assert out.present["occ"]
    assert out.present["vfm"]
    assert out.present["depth"]
    out.total.backward()
    assert outputs.sem_logits.grad is not None
    assert outputs.sem_logits.grad.abs().sum().item() == 0.0
    assert outputs.occ_logit.grad.abs().sum().item() > 0


def test_absent_vfm_and_depth() -> None:
    loss = QueryOccLoss()
    outputs, t = _make_outputs(), _make_targets()
    t["vfm_mask"] = torch.zeros(B, Q, dtype=torch.bool)
    t["vfm"] = torch.full((B, Q, D), float("nan"))  # masked targets may be garbage
    t["depth_target_m"] = torch.zeros(B, N, HF, WF)
    out = loss(outputs, **t)
    assert not out.present["vfm"]
    assert not out.present["depth"]
    assert out.terms["vfm"].item() == 0.0
    assert out.terms["depth"].item() == 0.0
    assert out.finite
    out.total.backward()
    for grad in (outputs.vfm.grad, t["depth_logits"].grad):
        assert grad is not None
        assert grad.abs().sum().item() == 0.0
    # No VFM head and no VFM targets at all is fine too.
    no_head = loss(_make_outputs(with_vfm=False), occ=t["occ"], sem=t["sem"])
    assert not no_head.present["vfm"]
    assert not no_head.present["depth"]


def test_a_sample_without_labels_gets_zero_gradient_and_does_not_dilute() -> None:
    loss = QueryOccLoss(class_weights="none")
    outputs, t = _make_outputs(), _make_targets()
    t["sem"][1] = -1  # e.g. an AV2 sample in a mixed batch
    out = loss(outputs, occ=t["occ"], sem=t["sem"])
    only_first = F.cross_entropy(outputs.sem_logits[0], t["sem"][0], ignore_index=-1)
    assert out.terms["sem"].item() == pytest.approx(0.5 * only_first.item(), rel=1e-6)
    out.total.backward()
    grad = outputs.sem_logits.grad
    assert grad is not None
    assert grad[1].abs().sum().item() == 0.0
    assert grad[0].abs().sum().item() > 0
    occ_only = F.binary_cross_entropy_with_logits(outputs.occ_logit[1], t["occ"][1]).item()
    assert out.per_sample[1].item() == pytest.approx(occ_only, rel=1e-6)


def test_per_sample_of_identical_samples_equals_total() -> None:
    loss = QueryOccLoss()
    outputs, t = _make_outputs(), _make_targets()
    for v in (*_heads(outputs), *t.values()):
        if v.ndim >= 2 and v.shape[0] == B:
            v.data[1] = v.data[0]
    t["camera_mask"][:] = True
    out = loss(outputs, **t)
    assert out.per_sample.tolist() == pytest.approx([out.total.item()] * B, rel=1e-5)


def test_non_finite_terms_do_not_propagate() -> None:
    loss = QueryOccLoss()
    outputs, t = _make_outputs(), _make_targets()
    outputs.occ_logit.data[0, 0] = float("nan")
    out = loss(outputs, **t)
    assert not out.finite
    assert out.total.item() == 0.0
    assert out.total.grad_fn is not None
    assert torch.isnan(out.terms["occ"])
    out.total.backward()
    for grad in (*(v.grad for v in _heads(outputs)), t["depth_logits"].grad):
        assert grad is not None  # every head takes part (DDP), with an exactly zero gradient
        assert grad.abs().sum().item() == 0.0


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_raise_clear_errors() -> None:
    loss = QueryOccLoss()
    outputs, t = _make_outputs(with_vfm=False), _make_targets()
    with pytest.raises(ValueError, match=r"outputs\.vfm is missing \(the batch has VFM targets\)"):
        loss(outputs, occ=t["occ"], sem=t["sem"], vfm=t["vfm"], vfm_mask=t["vfm_mask"])
    with pytest.raises(ValueError, match="depth_logits, depth_target_m and depth_bins_m together"):
        loss(outputs, occ=t["occ"], sem=t["sem"], depth_logits=t["depth_logits"])
    coarse = {**t, "depth_target_m": t["depth_target_m"][..., ::2, ::2]}
    with pytest.raises(ValueError, match=r"supervision\.depth_stride must equal"):
        loss(_make_outputs(), **coarse)
    with pytest.raises(ValueError, match=r"sem must have shape \(2, 12\)"):
        loss(outputs, occ=t["occ"], sem=t["sem"][:, :5])
    with pytest.raises(TypeError, match="sem_logits"):  # the type has no answer without it
        QueryOutputs(occ_logit=outputs.occ_logit)  # type: ignore[call-arg]
