"""``make demo``: generate simtown if missing, train the tiny model on CPU, test the best checkpoint.

It runs what a user would type (``queryocc-sim``, ``queryocc-cli fit``, ``queryocc-cli test``) in
one process, so the best checkpoint of the fit is known to the test; the world is written through
:func:`simtown.exports.ensure_simtown_nuscenes` (what ``queryocc-sim`` runs)::

    queryocc-sim --out data/simtown --scenes 16 --frames 10 --seed 0 --val-scenes 4
    queryocc-cli fit  --config configs/demo.yaml
    queryocc-cli test --config configs/demo.yaml --ckpt_path <best checkpoint of the fit>
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from queryocc_pl.cli.main import cli_main
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.evaluation.run_dir import run_report_dir
from simtown.exports import SimtownWorld, ensure_simtown_nuscenes

#: The demo's simtown split: many short scenes, so that built blocks, parks and plazas all occur in
#: training (8 scenes x 20 frames left the val parks unlike anything trained on).
#: (``SimtownWorld``'s defaults, the ``prepare_simtown`` block of ``configs/demo.yaml``)
DEMO_WORLD = SimtownWorld()
DEMO_SIM = {key: getattr(DEMO_WORLD, key) for key in ("scenes", "frames", "seed", "val_scenes")}
SUMMARY_KEYS = ("RayIoU", "RayIoU@1", "RayIoU@2", "RayIoU@4", "mIoU", "mIoU_dynamic", "IoU_geo")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="queryocc-demo", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/demo.yaml")
    parser.add_argument(
        "--data", default="data/simtown", help="simtown dataroot (generated if missing)"
    )
    parser.add_argument(
        "extra", nargs="*", help="extra queryocc-cli overrides, e.g. --trainer.max_steps=10"
    )
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    # the package's messages at INFO on stderr: the fit's progress lines among them
    configure_console_logging(args, argv)
    start = time.perf_counter()

    data = Path(args.data)
    mismatch = _other_simtown(data)
    if mismatch:
        print(f"[demo] {mismatch}", file=sys.stderr)
        return 2
    if not (data / "v1.0-simtown" / "sample.json").is_file():
        print(f"[demo] generating simtown in {data} (cached for later runs)", flush=True)
        try:
            ensure_simtown_nuscenes(data, DEMO_WORLD.config(), DEMO_WORLD.workers)
        except ValueError as err:
            print(f"[demo] {err}", file=sys.stderr)
            return 2
    overrides = [f"--data.init_args.dataroot={data}", *args.extra]

    print(f"[demo] training: queryocc-cli fit --config {args.config}", flush=True)
    if argv is None:  # run as the console command: its arguments are not LightningCLI's
        sys.argv[1:] = []  # (which warns when it is given both)
    fit = cli_main(["fit", "--config", args.config, *overrides])
    best = (
        fit.trainer.checkpoint_callback.best_model_path if fit.trainer.checkpoint_callback else ""
    )
    if not best:  # no validation ran: the newest last.ckpt (LastCheckpoint)
        best = next(
            (c.last_model_path for c in fit.trainer.checkpoint_callbacks if c.last_model_path), ""
        )
    print(
        f"[demo] testing: queryocc-cli test --config {args.config} --ckpt_path {best}", flush=True
    )
    test = cli_main(["test", "--config", args.config, "--ckpt_path", best, *overrides])
    report_path = run_report_dir(test.trainer) / "test_metrics.json"
    report = json.loads(report_path.read_text())
    print("\n[demo] summary (simtown val, 15-class self-supervised protocol):")
    for key in SUMMARY_KEYS:
        value = report.get(key)
        print(f"  {key:<14} {'-' if value is None else f'{value:.4f}'}")
    print(f"[demo] metrics: {report_path}")
    print(f"[demo] checkpoint: {best}")
    print(f"[demo] total time {time.perf_counter() - start:.0f} s")
    return 0


def _other_simtown(data: Path) -> str | None:
    """Why ``data`` cannot serve as the demo's simtown split (None if it can, or is absent)."""
    record = data / "SIMTOWN.json"
    if not record.is_file():
        return None
    try:
        params = json.loads(record.read_text())
    except (OSError, json.JSONDecodeError) as err:
        return f"{record} is unreadable ({err}); delete {data} to regenerate it"
    found = {key: params.get(key) for key in DEMO_SIM}
    if found == DEMO_SIM:
        return None
    return (
        f"{data} holds a simtown generated with {found}, but the demo trains on {DEMO_SIM}: "
        f"move or delete {data} to regenerate it, or pass --data DIR for a new folder"
    )


if __name__ == "__main__":
    sys.exit(main())
