"""``queryocc-prep --shard K/N``: N concurrent processes on one cache partition the work, survive a
kill, and leave exactly the cache one unsharded run leaves (entries and manifest, byte for byte)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from queryocc_pl.pseudolabels.images import PrepError
from queryocc_pl.pseudolabels.runner import Shard

DRIVER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
    from queryocc_pl.pseudolabels.runner import ProductSpec, Shard, run_resumable

    out, shard, delay_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
    cache = PseudoLabelCache(out)
    items = [f"samples/CAM_{i % 6}/{i:04d}.jpg" for i in range(36)]

    def process(rel):
        time.sleep(delay_s)  # a provider's work per image
        seed = sum(rel.encode())
        cache.write_depth(rel, np.random.default_rng(seed).uniform(1, 80, (9, 16)))

    run_resumable(
        cache, [ProductSpec("depth", "test", "1", {"seed": 1})], items,
        lambda rel: cache.has("depth", rel), process, progress=False,
        shard=None if shard == "-" else Shard.parse(shard),
    )
    """
)


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _driver(out: Path, shard: str, delay_s: float) -> subprocess.Popen[bytes]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(out), shard, str(delay_s)], env=env)


def _entries(out: Path) -> int:
    return len(list((out / "depth").rglob("*.npy"))) if (out / "depth").is_dir() else 0


def test_shards_partition_the_items_deterministically() -> None:
    items = list(range(10))
    parts = [Shard(k, 3).select(items) for k in range(3)]
    assert parts == [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    assert sorted(i for part in parts for i in part) == items
    assert Shard.parse("2/3") == Shard(2, 3)
    for bad in ("3/3", "-1/2", "1", "a/b", "0/0"):
        with pytest.raises(PrepError, match="--shard"):
            Shard.parse(bad)


def test_shard_auto_reads_torchrun_and_slurm(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in ("RANK", "WORLD_SIZE", "SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT"):
        monkeypatch.delenv(key, raising=False)
    with pytest.raises(PrepError, match="--shard auto"):
        Shard.parse("auto")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "5")
    monkeypatch.setenv("SLURM_ARRAY_TASK_MIN", "4")
    monkeypatch.setenv("SLURM_ARRAY_TASK_COUNT", "3")
    assert Shard.parse("auto") == Shard(1, 3)
    monkeypatch.setenv("RANK", "2")
    monkeypatch.setenv("WORLD_SIZE", "4")
    assert Shard.parse("auto") == Shard(2, 4)  # torchrun first


@pytest.mark.slow
def test_three_concurrent_shards_and_a_kill_equal_one_unsharded_run(tmp_path: Path) -> None:
    reference = tmp_path / "unsharded"
    assert _driver(reference, "-", 0.0).wait(timeout=120) == 0

    out = tmp_path / "sharded"
    victim = _driver(out, "0/3", 0.05)  # 12 items, 50 ms each
    others = [_driver(out, f"{k}/3", 0.01) for k in (1, 2)]
    deadline = time.monotonic() + 60
    while _entries(out) < 3:  # the victim has written some of its items
        assert victim.poll() is None, "shard 0 ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    victim.send_signal(signal.SIGKILL)
    assert victim.wait(timeout=30) == -signal.SIGKILL
    assert all(p.wait(timeout=120) == 0 for p in others)
    manifest = (out / "manifest.json").read_text()
    assert '"complete": false' in manifest  # shard 0 never finished
    assert '"shards_done": [\n        1,\n        2\n      ]' in manifest
    assert _tree(out) != _tree(reference)

    assert _driver(out, "0/3", 0.0).wait(timeout=120) == 0  # the killed shard, resumed
    assert _tree(out) == _tree(reference)  # every entry and the manifest, byte for byte
    assert not (out / ".manifest.lock").exists()


@pytest.mark.slow
def test_queryocc_prep_shards_through_the_cli(simtown_root: Path, tmp_path: Path) -> None:
    """The real command with the lidar provider: three shards at once == one unsharded run."""
    prep = Path(sys.executable).parent / "queryocc-prep"
    base = ["depth", "--provider", "lidar", "--dataroot", str(simtown_root)]
    base += ["--version", "v1.0-simtown", "--split", "train", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    whole = subprocess.run([prep, *base, "--out", tmp_path / "whole"], env=env, timeout=300)
    assert whole.returncode == 0
    shards = [
        subprocess.Popen(
            [prep, *base, "--out", tmp_path / "shards", "--shard", f"{k}/3"],
            env=env,
            stdout=subprocess.PIPE,
        )
        for k in range(3)
    ]
    outputs = [p.communicate(timeout=300)[0] for p in shards]
    assert [p.returncode for p in shards] == [0, 0, 0]
    assert any(b'"complete": true' in o for o in outputs)  # the last shard to finish
    assert all(b'"images_per_s"' in o and b'"shard"' in o for o in outputs)
    assert _tree(tmp_path / "shards") == _tree(tmp_path / "whole")
    bad = subprocess.run([prep, *base, "--out", tmp_path / "x", "--shard", "3/3"], env=env)
    assert bad.returncode == 2
