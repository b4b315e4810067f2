"""``key_source``: which ``--config`` file or command-line argument set a key, as jsonargparse
reads them (later over earlier, ``init_args`` optional, a nested ``*.yaml`` file relative to
the file naming it, list indices), else the default."""

from __future__ import annotations

from pathlib import Path

from queryocc_pl.cli.config_sources import key_path, key_source, key_sources

SOURCE = "data.init_args.supervision.source"


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_key_path_drops_init_args_and_keeps_indices() -> None:
    assert key_path("data.init_args.datasets[1].init_args.supervision.source") == [
        "data",
        "datasets",
        1,
        "supervision",
        "source",
    ]
    assert key_path("not a key") == []


def test_the_last_file_that_sets_the_key_wins(tmp_path: Path) -> None:
    base = _write(
        tmp_path / "base.yaml", "data:\n  init_args:\n    supervision:\n      source: pseudo\n"
    )
    other = _write(tmp_path / "other.yaml", "model:\n  init_args:\n    lr: 0.1\n")
    short = _write(tmp_path / "short.yaml", "data:\n  supervision:\n    source: lidar\n")
    args = ["fit", "--config", str(base), "--config", str(other)]
    assert key_source(SOURCE, args) == str(base)  # other.yaml does not set it
    assert key_source(SOURCE, [*args, f"--config={short}"]) == str(short)  # no init_args level
    assert key_source("data.init_args.supervision.render_rays", args) == "the default"


def test_the_command_line_wins_over_files_and_sets_keys_below_it(tmp_path: Path) -> None:
    base = _write(
        tmp_path / "base.yaml", "data:\n  init_args:\n    supervision:\n      source: pseudo\n"
    )
    args = ["fit", "--config", str(base)]
    assert key_source(SOURCE, [*args, "--data.init_args.supervision.source=lidar"]) == (
        "the command line"
    )
    assert key_source(SOURCE, [*args, "--data.supervision", "{source: lidar}"]) == (
        "the command line"
    )
    assert key_source(SOURCE, [*args, "--data.init_args.supervision.n_queries=5"]) == str(base)


def test_a_nested_file_is_read_relative_to_the_file_naming_it(tmp_path: Path) -> None:
    _write(tmp_path / "configs" / "model" / "m.yaml", "init_args:\n  network:\n    hidden_dim: 8\n")
    main = _write(tmp_path / "configs" / "main.yaml", "model: model/m.yaml\n")
    args = ["fit", "--config", str(main)]
    assert key_source("model.init_args.network.hidden_dim", args) == str(main)
    assert key_source("model.init_args.network.depth", args) == "the default"


def test_list_indices_select_a_mixture_child(tmp_path: Path) -> None:
    mixed = _write(
        tmp_path / "mixed.yaml",
        "data:\n  init_args:\n    datasets:\n"
        "      - init_args: {supervision: {source: pseudo}}\n"
        "      - init_args: {supervision: {n_queries: 10}}\n",
    )
    args = ["fit", "--config", str(mixed)]
    assert key_source("data.init_args.datasets[0].init_args.supervision.source", args) == str(mixed)
    assert key_source("data.init_args.datasets[1].init_args.supervision.source", args) == (
        "the default"
    )
    assert key_source("data.init_args.datasets[2].init_args.supervision.source", args) == (
        "the default"
    )
    assert key_sources("data.init_args.datasets[0].init_args.supervision", ("source",), args) == (
        f" (data.init_args.datasets[0].init_args.supervision.source from {mixed})"
    )
    assert key_sources("data", (), args) == ""
