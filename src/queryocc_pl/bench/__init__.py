"""Benchmarks behind ``queryocc-bench``: each module adds a subcommand that prints one JSON object.

A benchmark module exposes ``add_arguments(parser)`` and ``run(args) -> dict``.
"""
