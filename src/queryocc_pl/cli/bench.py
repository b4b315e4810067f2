"""``queryocc-bench``: speed and memory benchmarks that print one JSON object each.

Subcommands are modules of :mod:`queryocc_pl.bench` (``data``, ``export``, ``gpu``, ``model``, ``queries``, ``rayiou``), imported
only when chosen so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from queryocc_pl.console import add_common_arguments, configure_console_logging

#: subcommand -> (module, one-line help)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "data": ("queryocc_pl.bench.data", "one training sample's cost through the config's dataset"),
    "export": ("queryocc_pl.bench.export", "an ONNX export in onnxruntime vs eager PyTorch"),
    "gpu": ("queryocc_pl.bench.gpu", "the accelerator figures in one JSON (make bench-gpu)"),
    "model": ("queryocc_pl.bench.model", "per-stage forward latency and memory of the network"),
    "queries": ("queryocc_pl.bench.queries", "4D query generation throughput per sample"),
    "rayiou": ("queryocc_pl.bench.rayiou", "RayIoU evaluation time per sample"),
}


def main(argv: list[str] | None = None) -> int:
    given = argv
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="queryocc-bench", description=__doc__.splitlines()[0])
    add_common_arguments(parser)
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in BENCHMARKS.items():
        sub_parser = sub.add_parser(name, help=help_text)
        sub_parser.set_defaults(_module=module_name)
        if name == chosen:
            importlib.import_module(module_name).add_arguments(sub_parser)
    args = parser.parse_args(argv)
    configure_console_logging(args, given)
    try:
        result = importlib.import_module(args._module).run(args)
    except (ValueError, FileNotFoundError) as err:  # bad input: the message names it
        print(f"queryocc-bench {args.benchmark}: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
