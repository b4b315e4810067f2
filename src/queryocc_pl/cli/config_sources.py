"""Where a setting of a ``queryocc-cli`` run came from: the last command-line argument or
``--config`` file that sets it, else its default.

A refused combination of settings (e.g. ``supervision.source: lidar`` with rendering rays) is
fixed in a file the user chose, not in the key alone: the message says which file set each
key. Files are read as jsonargparse reads them, later ones over earlier ones: a key is set by a
file when its YAML holds the key's path, with ``init_args`` optional at each class level and a
string ending in ``.yaml`` standing for a config file of its own (``model: model/tiny.yaml``,
relative to the file that names it). A command-line ``--a.b=v`` or ``--a.b v`` sets ``a.b`` and
every key below it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

#: a dotted key's part: a name and optional list indices (``datasets[0]``)
_PART = re.compile(r"(?P<name>[A-Za-z_]\w*)(?P<indices>(?:\[\d+\])*)")


def config_files(args: list[str]) -> list[Path]:
    """The files of the ``--config FILE`` / ``--config=FILE`` / ``-c FILE`` arguments, in order
    (values that are not files, e.g. inline YAML, are left to jsonargparse)."""
    found: list[str] = []
    for i, token in enumerate(args):
        if not isinstance(token, str):
            continue
        if token in ("--config", "-c") and i + 1 < len(args):
            found.append(str(args[i + 1]))
        elif token.startswith("--config="):
            found.append(token.split("=", 1)[1])
    return [Path(name) for name in found if Path(name).is_file()]


def key_path(dotted: str) -> list[str | int]:
    """``data.init_args.datasets[0].init_args.supervision.source`` -> ``['data', 'datasets', 0,
    'supervision', 'source']`` (``init_args`` dropped: a config may give it or not)."""
    path: list[str | int] = []
    for part in dotted.split("."):
        match = _PART.fullmatch(part)
        if match is None:
            return []
        if match["name"] != "init_args":
            path.append(match["name"])
        path.extend(int(i) for i in re.findall(r"\d+", match["indices"]))
    return path


def _yaml_sets(node: Any, path: list[str | int], folder: Path) -> bool:
    """Whether the YAML ``node`` (read from a file in ``folder``) holds ``path``."""
    for step in path:
        if isinstance(node, str) and node.endswith((".yaml", ".yml")):
            nested = folder / node
            if not nested.is_file():
                return False
            node, folder = yaml.safe_load(nested.read_text()), nested.parent
        if isinstance(node, dict) and step not in node and isinstance(node.get("init_args"), dict):
            node = node["init_args"]
        if isinstance(step, int):
            if not isinstance(node, list) or step >= len(node):
                return False
            node = node[step]
        elif isinstance(node, dict) and step in node:
            node = node[step]
        else:
            return False
    return True


def _command_line_key(token: str) -> list[str | int] | None:
    """The key path of a ``--a.b=v`` / ``--a.b`` argument; None for anything else."""
    if not token.startswith("--") or token.startswith("--config"):
        return None
    return key_path(token[2:].split("=", 1)[0]) or None


def key_source(dotted: str, args: list[str]) -> str:
    """Where the value of ``dotted`` in a run of ``args`` comes from: ``the command line``,
    ``FILE`` (the last ``--config`` that sets it) or ``the default``."""
    path = key_path(dotted)
    if not path:
        return "the default"
    for token in reversed([t for t in args if isinstance(t, str)]):
        given = _command_line_key(token)
        if given is not None and path[: len(given)] == given:
            return "the command line"
    for file in reversed(config_files(args)):
        try:
            document = yaml.safe_load(file.read_text())
        except (OSError, yaml.YAMLError):
            continue  # reported by check_config_files
        if _yaml_sets(document, path, file.parent):
            return str(file)
    return "the default"


def key_sources(prefix: str, keys: tuple[str, ...], args: list[str]) -> str:
    """``"(PREFIX.a from FILE, PREFIX.b from the default)"``; empty without keys."""
    if not keys:
        return ""
    named = [f"{prefix}.{key} from {key_source(f'{prefix}.{key}', args)}" for key in keys]
    return f" ({', '.join(named)})"
