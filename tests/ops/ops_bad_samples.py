"""Synthetic evaluation sets with unreadable items, for the bad-sample tests under DDP.

Importable by the torchrun worker (``ddp_bad_samples_worker.py``, through PYTHONPATH) and by the
tests; built on ``ops_synthetic``'s samples.
"""

from __future__ import annotations

from ops_synthetic import SyntheticDataModule, _make_sample
from torch.utils.data import Dataset

from queryocc_pl.data import BadSample, QueryOccSample
from queryocc_pl.data.sampling import unpack_index


class ListedDataset(Dataset):
    """Synthetic samples ``ids`` (``token<id>``); those in ``bad`` are unreadable markers."""

    def __init__(self, ids: list[int], bad: frozenset[int], eval_targets: bool) -> None:
        self.ids, self.bad, self.eval_targets = ids, bad, eval_targets

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample | BadSample:
        index, epoch = unpack_index(item)
        i = self.ids[index]
        if i in self.bad:
            return BadSample(dataset="nuscenes", token=f"token{i}", error="OSError: unreadable")
        return _make_sample(i, epoch, eval_targets=self.eval_targets)


class BadSampleDataModule(SyntheticDataModule):
    """Test and predict sets of samples ``ids``, the ``bad`` ones unreadable."""

    def __init__(self, ids: list[int], bad: list[int], eval_batch_size: int = 1) -> None:
        super().__init__(n_train=2, n_val=1, n_test=len(ids), eval_batch_size=eval_batch_size)
        self.ids, self.bad = list(ids), frozenset(bad)

    def setup(self, stage: str | None = None) -> None:
        super().setup(stage)
        self.test_set = ListedDataset(self.ids, self.bad, eval_targets=True)
        self.predict_set = ListedDataset(self.ids, self.bad, eval_targets=False)
