"""``queryocc-cli``: the LightningCLI entry point (``fit``, ``validate``, ``test``, ``predict``).

Configs follow the Lightning layout ``seed_everything / trainer / model / data``. ``model`` and
``data`` are given by ``class_path`` (subclass mode), so any LightningModule / LightningDataModule
of the project — or of a user's package — can be chosen from YAML alone::

    queryocc-cli fit --config configs/demo.yaml
    queryocc-cli test --config configs/demo.yaml --ckpt_path best

With ``--ckpt_path``, LightningCLI 2.6 replaces the model's configuration by the hyper-parameters
saved in the checkpoint, command line included. Here ``--model.<key>`` arguments given on the
command line are applied again afterwards, so that evaluation settings can be changed at test
time (``test --ckpt_path C --model.init_args.occ_threshold 0.6``).
"""

from __future__ import annotations

import os
import sys
from typing import Any

from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI


def model_override_keys(args: list[str]) -> list[str]:
    """The config keys of the ``--model.<key> value`` / ``--model.<key>=value`` arguments."""
    return [
        token[2:].split("=", 1)[0]
        for token in args
        if isinstance(token, str) and token.startswith("--model.")
    ]


class QueryOccCLI(LightningCLI):
    """LightningCLI with the project's defaults (subclass mode for model and data)."""

    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        self._command_line = list(sys.argv[1:]) if args is None else args
        super().parse_arguments(parser, args)

    def _parse_ckpt_path(self) -> None:
        """Checkpoint hyper-parameters first (Lightning), then the command line's ``--model.*``."""
        subcommand = self.config.get("subcommand")
        command_line = getattr(self, "_command_line", None)
        keys = model_override_keys(command_line) if isinstance(command_line, list) else []
        if not subcommand or not keys:
            super()._parse_ckpt_path()
            return
        given = self.config[subcommand].clone()  # parsed from the files and the command line
        super()._parse_ckpt_path()
        merged = self.config[subcommand]
        for key in keys:
            # `--model.occ_threshold` is shorthand for `--model.init_args.occ_threshold`
            candidates = [key, key.replace("model.", "model.init_args.", 1)]
            found = next((k for k in candidates if k in given), None)
            if found is not None:
                merged[found] = given[found]


def cli_main(args: list[str] | dict[str, Any] | None = None, run: bool = True) -> QueryOccCLI:
    """Build (and by default run) the CLI; tests pass ``args`` instead of using ``sys.argv``."""
    os.environ.setdefault("WANDB_MODE", "offline")
    return QueryOccCLI(
        model_class=LightningModule,
        datamodule_class=LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        args=args,
        run=run,
        auto_configure_optimizers=False,
    )


if __name__ == "__main__":
    cli_main()
