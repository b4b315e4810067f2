"""Exact resume: stop at step k, resume from the checkpoint, reach step k+m with the same
parameters, LR-schedule position and sampler position as an uninterrupted run."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
from ops_synthetic import SyntheticDataModule, _make_network_config

from queryocc_pl.data.mixed_datamodule import MixedDataModule
from queryocc_pl.data.mixed_sampler import WeightedMixSampler
from queryocc_pl.data.sampling import EpochIndexSampler, ResumableDataLoader, unpack_index
from queryocc_pl.model.lightning_module import QueryOccModule


def _make_module() -> QueryOccModule:
    return QueryOccModule(network=_make_network_config(), warmup_steps=2, lr=1e-3)


def _make_trainer(root: Path, max_steps: int, callbacks: list | None = None) -> pl.Trainer:
    return pl.Trainer(
        default_root_dir=root,
        accelerator="cpu",
        max_steps=max_steps,
        limit_val_batches=0,
        logger=False,
        callbacks=callbacks or [],
        enable_checkpointing=bool(callbacks),
        enable_progress_bar=False,
        enable_model_summary=False,
        deterministic=True,
    )


class _StopAt(pl.Callback):
    """Interrupts training after ``step`` optimiser steps (a pre-empted job)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer: pl.Trainer, *args: object) -> None:
        if trainer.global_step >= self.step:
            trainer.should_stop = True


def _single() -> SyntheticDataModule:
    return SyntheticDataModule(n_train=6, batch_size=2)  # 3 steps per epoch


def _mixed() -> MixedDataModule:
    """Two children of 6 and 4 samples drawn 2:1, 6 samples (3 steps) per epoch."""
    return MixedDataModule(
        [SyntheticDataModule(n_train=6), SyntheticDataModule(n_train=4)],
        weights=[2.0, 1.0],
        batch_size=2,
        num_workers=0,
        pin_memory=False,
        samples_per_epoch=6,
    )


def _fit(
    root: Path, max_steps: int, ckpt_path: str | None = None, stop_at: int = 0, make_data=_single
):
    pl.seed_everything(0)
    module = _make_module()
    data = make_data()
    callbacks: list[pl.Callback] = []
    if stop_at:
        callbacks.append(_StopAt(stop_at))
    if stop_at or ckpt_path:
        callbacks.append(
            pl.callbacks.ModelCheckpoint(
                dirpath=root / "ckpt", every_n_train_steps=stop_at or max_steps, save_last=True
            )
        )
    trainer = _make_trainer(root, max_steps, callbacks)
    trainer.fit(module, datamodule=data, ckpt_path=ckpt_path, weights_only=ckpt_path is not None)
    return module, trainer, data


def _seen(data: SyntheticDataModule | MixedDataModule) -> list[list[tuple[int, int]]]:
    """The ``(index, epoch)`` pairs each synthetic train set was asked for, in order."""
    children = data.datasets if isinstance(data, MixedDataModule) else [data]
    return [dm.train_set.seen for dm in children]


@pytest.mark.parametrize(
    ("make_data", "stop_at"),
    [
        pytest.param(_single, 2, id="mid_epoch-single", marks=pytest.mark.slow),
        pytest.param(_mixed, 2, id="mid_epoch-mixed"),
        pytest.param(_single, 3, id="epoch_end-single"),
        pytest.param(_mixed, 3, id="epoch_end-mixed", marks=pytest.mark.slow),
    ],
)  # make test: each stop and each data kind once; make test-all: the four pairs
def test_resume_from_step_k_matches_an_uninterrupted_run(
    tmp_path: Path, stop_at: int, make_data
) -> None:
    total = 5
    reference, ref_trainer, ref_data = _fit(tmp_path / "ref", total, make_data=make_data)

    _, stopped, stopped_data = _fit(tmp_path / "run", total, stop_at=stop_at, make_data=make_data)
    assert stopped.global_step == stop_at
    last = tmp_path / "run" / "ckpt" / "last.ckpt"
    assert last.is_file()
    resumed, trainer, data = _fit(
        tmp_path / "resumed", total, ckpt_path=str(last), make_data=make_data
    )

    assert trainer.global_step == ref_trainer.global_step == total
    # the resumed run trained on exactly the samples the reference saw after step k: per train
    # set, the reference's requests minus those the stopped run made
    for ref_seen, before, after in zip(
        _seen(ref_data), _seen(stopped_data), _seen(data), strict=True
    ):
        assert before + after == ref_seen
    assert sum(len(s) for s in _seen(data)) == 2 * (total - stop_at)
    lr = trainer.optimizers[0].param_groups[1]["lr"]
    assert lr == pytest.approx(ref_trainer.optimizers[0].param_groups[1]["lr"], rel=1e-12)
    for (name, a), b in zip(
        reference.state_dict().items(), resumed.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=f"parameter {name}")


def test_sampler_state_skips_the_consumed_share_once() -> None:
    sampler = EpochIndexSampler(7, shuffle=True, seed=3)
    sampler.set_epoch(2)
    full = list(sampler)
    sampler.load_state_dict({"epoch": 2, "consumed": 4, "seed": 3})
    assert list(sampler) == full[4:]
    assert list(sampler) == full  # the skip applies to one pass only
    assert len(sampler) == 7
    with pytest.raises(ValueError, match="seed 5 but the datamodule has seed 3"):
        sampler.load_state_dict({"epoch": 0, "consumed": 1, "seed": 5})
    with pytest.raises(ValueError, match="key 'consumed' missing"):
        sampler.load_state_dict({"epoch": 0})


def test_mixture_sampler_state_skips_the_consumed_share_once() -> None:
    sampler = WeightedMixSampler([5, 3], [1.0, 1.0], num_samples=9, seed=4, rank=1, world_size=2)
    sampler.set_epoch(1)
    full = list(sampler)
    assert len(full) == 5
    sampler.load_state_dict({"epoch": 1, "consumed": 2, "seed": 4})
    assert list(sampler) == full[2:]
    assert list(sampler) == full
    sampler.load_state_dict({"epoch": 0, "consumed": 2, "seed": 4})
    sampler.set_epoch(1)  # the saved epoch ended: the next one starts from its beginning
    assert list(sampler) == full
    with pytest.raises(ValueError, match="seed 1 but the datamodule has seed 4"):
        sampler.load_state_dict({"epoch": 0, "consumed": 1, "seed": 1})


class _Positions(torch.utils.data.Dataset):
    def __len__(self) -> int:
        return 10

    def __getitem__(self, item: tuple[int, int]) -> int:
        return unpack_index(item)[0]


def test_loader_state_counts_the_trainers_batches_not_the_prefetched_ones() -> None:
    done = [0]
    loader = ResumableDataLoader(
        _Positions(),
        batch_size=3,
        sampler=EpochIndexSampler(10, shuffle=False),
        batches_done=lambda: done[0],
        collate_fn=lambda items: items,
    )
    it = iter(loader)
    assert next(it) == [0, 1, 2]
    next(it)  # the loop prefetched a second batch but finished only the first
    done[0] = 1
    assert loader.state_dict() == {"epoch": 0, "consumed": 3, "seed": 0}
    loader.load_state_dict(loader.state_dict())
    assert [b for batch in loader for b in batch] == [3, 4, 5, 6, 7, 8, 9]
    with pytest.raises(ValueError, match="sampler must be an EpochIndexSampler"):
        ResumableDataLoader(_Positions(), sampler=None)
