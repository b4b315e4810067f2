"""``queryocc-cli``: the LightningCLI entry point (``fit``, ``validate``, ``test``, ``predict``).

Configs follow the Lightning layout ``seed_everything / trainer / model / data``. ``model`` and
``data`` are given by ``class_path`` (subclass mode), so any LightningModule / LightningDataModule
of the project — or of a user's package — can be chosen from YAML alone::

    queryocc-cli fit --config configs/demo.yaml
    queryocc-cli test --config configs/demo.yaml --ckpt_path best

With ``--ckpt_path``, LightningCLI 2.6 replaces the model's configuration by the hyper-parameters
saved in the checkpoint, command line included. Here ``--model.<key>`` arguments given on the
command line are applied again afterwards, so that evaluation settings can be changed at test
time (``test --ckpt_path C --model.init_args.occ_threshold 0.6``). The class uses LightningCLI's
public hooks only (``parse_arguments``, ``before_instantiate_classes``, ``instantiate_classes``,
``before_<subcommand>``); it relies on LightningCLI merging the checkpoint's hyper-parameters
between the first two, which the CLI tests check (the replaced settings are printed, the command
line's value wins).

``--ckpt_path last`` means the newest ``last*.ckpt`` of any run in the config's output folder
(:mod:`queryocc_pl.cli.run_folders`); ``fit`` then continues that run: same logger version, and
under wandb the same run id; without any previous run it starts a new one (so a SLURM/requeue
script can always pass it). ``validate/test/predict --ckpt_path best`` take the best checkpoint
that run's ``ModelCheckpoint`` recorded, so ``fit && test --ckpt_path best`` works. With a checkpoint the backbone is built without pretrained weights
(the checkpoint holds them); without one, the configured weights are checked before the model is
built or any data is read (:func:`queryocc_pl.model.pretrained.check_encoder_weights`).

With a checkpoint, the model settings it replaces are printed (``model.init_args.lr: config 0.002
-> checkpoint 0.005``), and a checkpoint whose tensors do not fit the model is refused naming the
settings that differ. Each run's resolved config is written into its own run folder
(:mod:`queryocc_pl.cli.run_config`).

The console script exits 0 on success. An input error (a config, data or checkpoint file the
package refused, :class:`queryocc_pl.errors.QueryOccInputError`) exits 2 with one message naming
the file and what was expected (``QUERYOCC_DEBUG=1``: with its traceback); the config files are
checked before jsonargparse reads them, and the image size against the strides before the model
is built. Any other exception is a bug: its traceback, exit 1 (:mod:`queryocc_pl.cli.user_errors`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import inspect
import os
import sys
from pathlib import Path
from typing import Any

from jsonargparse import Namespace
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from queryocc_pl.cli.argument_errors import QueryOccArgumentParser
from queryocc_pl.cli.checkpoint_checks import (
    override_lines,
    read_checkpoint,
    size_mismatch_message,
)
from queryocc_pl.cli.config_checks import check_config_files, check_strides, check_supervision
from queryocc_pl.cli.quiet import prepare_wandb_loggers, quiet_third_party
from queryocc_pl.cli.run_config import RunConfigCallback
from queryocc_pl.cli.run_folders import (
    best_checkpoint,
    find_last_checkpoint,
    run_folders,
    version_of_checkpoint,
)
from queryocc_pl.cli.user_errors import (
    debug_requested,
    input_error_of,
    peer_failure_of,
    report_input_error,
    report_peer_failure,
)
from queryocc_pl.console import configure_logging, global_rank, version_string
from queryocc_pl.errors import CheckpointError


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
        """Parse, then resolve ``--ckpt_path last|best`` to a file, before LightningCLI reads the
        checkpoint's hyper-parameters into the config; the parsed model config is kept so that
        :meth:`before_instantiate_classes` can apply the command line's ``--model.*`` again."""
        command_line = list(sys.argv[1:]) if args is None else args
        self.command_line = command_line if isinstance(command_line, list) else []
        if isinstance(command_line, list):
            check_config_files(command_line)
        super().parse_arguments(parser, args)
        self.override_keys = (
            model_override_keys(command_line) if isinstance(command_line, list) else []
        )
        self.config_before_checkpoint = None
        self.checkpoint_read: tuple[Path, dict[str, Any]] | None = None  # one read per run
        subcommand = self.config.get("subcommand")
        if subcommand:
            self._resolve_ckpt_path(subcommand)
            if self.config[subcommand].get("ckpt_path"):
                self.config_before_checkpoint = self.config[subcommand].clone()

    def _apply_command_line_over_checkpoint(self, subcommand: str) -> None:
        """``--model.*`` of the command line wins over the checkpoint's hyper-parameters, and the
        settings the checkpoint replaced are printed."""
        given = self.config_before_checkpoint
        if given is None:
            return
        merged = self.config[subcommand]
        for key in self.override_keys:
            # `--model.occ_threshold` is shorthand for `--model.init_args.occ_threshold`
            candidates = [key, key.replace("model.", "model.init_args.", 1)]
            found = next((k for k in candidates if k in given), None)
            if found is not None:
                merged[found] = given[found]
        lines = override_lines(given.get("model"), merged.get("model"))
        if lines:
            _say(
                f"{subcommand}: the checkpoint's hyper-parameters replace the config's "
                "(--model.* on the command line wins):\n" + "\n".join(lines)
            )

    def _resolve_ckpt_path(self, subcommand: str) -> None:
        """``--ckpt_path last`` -> the newest last checkpoint of the config's runs; under ``fit``
        the logger continues the run that wrote it (same version / wandb id)."""
        config = self.config[subcommand]
        ckpt_path = config.get("ckpt_path")
        if not ckpt_path or ckpt_path == "hpc" or ckpt_path.startswith("registry"):
            return
        if ckpt_path == "best" and subcommand == "fit":
            return  # Lightning's meaning (the best of this process's fit)
        folders = run_folders(config.trainer)
        if ckpt_path == "best":
            found = find_last_checkpoint(folders)
            best = best_checkpoint(found.path) if found is not None else None
            if best is None:
                raise CheckpointError(
                    f"--ckpt_path best: no run under {folders.root} "
                    "recorded a best checkpoint (it needs a validation with the monitored metric)"
                    + ("" if found is None else f"; the newest run's last checkpoint: {found.path}")
                )
            config.ckpt_path = str(best)
            _say(f"{subcommand}: best checkpoint {best} (step {self._checkpoint_step(best)})")
            return
        if ckpt_path == "last":
            found = find_last_checkpoint(folders)
            if found is None:
                _say(
                    f"--ckpt_path last: no last*.ckpt under {folders.root}"
                    + (
                        f" or {', '.join(map(str, folders.extra_dirs))}"
                        if folders.extra_dirs
                        else ""
                    )
                    + ("; starting a new run" if subcommand == "fit" else "")
                )
                if subcommand != "fit":
                    raise CheckpointError("--ckpt_path last: no checkpoint to load")
                config.ckpt_path = None
                return
            path, version = found.path, found.version
        else:
            path = Path(ckpt_path)
            if not path.is_file():
                raise CheckpointError(f"--ckpt_path {path}: no such file")
            version = version_of_checkpoint(path, folders)
        config.ckpt_path = str(path)
        step = self._checkpoint_step(path)
        if subcommand == "fit" and version is not None and folders.version_key is not None:
            _set_logger_version(config.trainer, folders.version_key, version)
            _say(f"resuming run {version!r} at step {step} from {path}")
        else:
            _say(f"{subcommand}: checkpoint {path} (step {step})")

    def before_instantiate_classes(self) -> None:
        """After LightningCLI merged the checkpoint's hyper-parameters: the command line's
        ``--model.*`` again; then the strides and (without a checkpoint) the backbone weights are
        checked before any model or data is built."""
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        self._apply_command_line_over_checkpoint(subcommand)
        config = self.config[subcommand]
        check_strides(config.get("model"), config.get("data"))
        check_supervision(config.get("data"), self.command_line)
        if not config.get("ckpt_path"):
            _check_weights(config.get("model"), subcommand)

    def before_fit(self) -> None:
        self._check_checkpoint_fits("fit")

    def before_validate(self) -> None:
        self._check_checkpoint_fits("validate")

    def before_test(self) -> None:
        self._check_checkpoint_fits("test")

    def before_predict(self) -> None:
        self._check_checkpoint_fits("predict")

    def _read_checkpoint(self, path: Path) -> dict[str, Any]:
        """The checkpoint at ``path``, read once per run (memory-mapped); a file that is none
        raises :class:`CheckpointError`."""
        if self.checkpoint_read is None or self.checkpoint_read[0] != path:
            self.checkpoint_read = (path, read_checkpoint(path))
        return self.checkpoint_read[1]

    def _checkpoint_step(self, path: Path) -> int | str:
        """The ``global_step`` saved in the checkpoint at ``path``."""
        return self._read_checkpoint(path).get("global_step", "?")

    def _check_checkpoint_fits(self, subcommand: str) -> None:
        """A checkpoint whose tensors do not fit the built model: one message in config keys
        (instead of ``load_state_dict``'s line per tensor)."""
        ckpt_path = self.config[subcommand].get("ckpt_path")
        if not ckpt_path:
            return
        checkpoint = self._read_checkpoint(Path(ckpt_path))
        self.checkpoint_read = None  # Lightning loads it itself from here on
        model = self.config[subcommand].get("model")
        init_args = model.get("init_args") if isinstance(model, Namespace) else None
        message = size_mismatch_message(
            checkpoint["state_dict"],
            self.model.state_dict(),
            Path(ckpt_path),
            checkpoint.get("hyper_parameters"),
            init_args,
        )
        if message is not None:
            raise CheckpointError(message)

    def instantiate_classes(self) -> None:
        """With a checkpoint, backbones skip their pretrained weights (the checkpoint has them)."""
        subcommand = self.config.get("subcommand")
        from_checkpoint = bool(subcommand and self.config[subcommand].get("ckpt_path"))
        from queryocc_pl.model.pretrained import skip_pretrained_weights

        with skip_pretrained_weights() if from_checkpoint else contextlib.nullcontext():
            super().instantiate_classes()
        prepare_wandb_loggers(self.trainer.loggers)  # before wandb.init (cli/quiet.py)


def _say(message: str) -> None:
    """One line to stderr from global rank 0 (child processes of a DDP launch stay quiet)."""
    if global_rank() == 0:
        print(f"queryocc-cli: {message}", file=sys.stderr, flush=True)


def _set_logger_version(trainer: Any, key: str, version: str) -> None:
    logger = trainer.get("logger")
    if isinstance(logger, list):
        logger = logger[0] if logger else None
    if logger is None or logger is True:
        # Lightning's default logger: make it explicit so the version can be given
        from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

        try:
            import tensorboard  # noqa: F401

            class_path = f"{TensorBoardLogger.__module__}.TensorBoardLogger"
        except ImportError:
            class_path = f"{CSVLogger.__module__}.CSVLogger"
        root = trainer.get("default_root_dir") or "."
        trainer["logger"] = Namespace(
            class_path=class_path, init_args=Namespace(save_dir=root, version=version)
        )
        return
    if not hasattr(logger, "init_args") or logger.init_args is None:
        logger.init_args = Namespace()
    logger.init_args[key] = version


def _check_weights(model: Any, subcommand: str) -> None:
    """Exit 2 with the weights message when a QueryOccModule's backbone weights cannot load."""
    class_path = getattr(model, "class_path", None)
    if not class_path:
        return
    module_name, _, class_name = str(class_path).rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError):
        return  # jsonargparse reports it
    from queryocc_pl.model.config import EncoderConfig
    from queryocc_pl.model.lightning_module import QueryOccModule
    from queryocc_pl.model.pretrained import EncoderWeightsError, check_encoder_weights

    if not (isinstance(cls, type) and issubclass(cls, QueryOccModule)):
        return
    init_args = model.get("init_args") or {}
    network = init_args.get("network") if hasattr(init_args, "get") else None
    encoder = network.get("encoder") if hasattr(network, "get") else None
    if dataclasses.is_dataclass(encoder):
        encoder_config = encoder
    else:
        given = dict(encoder.items()) if hasattr(encoder, "items") else {}
        names = {f.name for f in dataclasses.fields(EncoderConfig)}
        encoder_config = EncoderConfig(**{k: v for k, v in given.items() if k in names})
    encoder_lr = init_args.get("encoder_lr") if hasattr(init_args, "get") else None
    if encoder_lr is None:
        encoder_lr = inspect.signature(cls.__init__).parameters["encoder_lr"].default
    try:
        check_encoder_weights(encoder_config, float(encoder_lr) if subcommand == "fit" else 1.0)
    except EncoderWeightsError as err:
        print(f"queryocc-cli {subcommand}: error: {err}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def cli_main(args: list[str] | dict[str, Any] | None = None, run: bool = True) -> QueryOccCLI:
    """Build (and by default run) the CLI; tests pass ``args`` instead of using ``sys.argv``."""
    os.environ.setdefault("WANDB_MODE", "offline")
    quiet_third_party()  # Lightning's tips and deprecations of its own (cli/quiet.py)
    return QueryOccCLI(
        model_class=LightningModule,
        datamodule_class=LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_callback=RunConfigCallback,
        parser_class=QueryOccArgumentParser,  # a bad value: one line naming the key
        parser_kwargs={"version": version_string()},  # jsonargparse prefixes the prog
        args=args,
        run=run,
        auto_configure_optimizers=False,
    )


def main() -> int:
    """Console script ``queryocc-cli``: 0 on success, 2 with one message on an input error
    (:mod:`queryocc_pl.cli.user_errors`); a bug raises (its traceback, exit 1).

    The package's log messages go to stderr at INFO on global rank 0 (``QUERYOCC_LOG=debug``
    or ``warning`` changes that; the CLI's own arguments belong to LightningCLI).
    """
    level = os.environ.get("QUERYOCC_LOG", "info").strip().lower()
    configure_logging(verbose=level == "debug", quiet=level in ("warning", "error"))
    try:
        cli_main()
    except Exception as err:
        if debug_requested():
            raise
        found = input_error_of(err)
        if found is not None:
            return report_input_error(found, sys.argv[1:])
        peer = peer_failure_of(err)
        if peer is not None:
            return report_peer_failure(peer, sys.argv[1:])
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
