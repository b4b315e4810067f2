"""Where the image backbone's weights come from, checked before anything is built.

Three sources, in this order (``EncoderConfig``):

* ``pretrained_file``: a local timm checkpoint (state dict of the full timm model);
* ``pretrained: true`` (or a timm tag): timm's weights of ``backbone``, read from the user's
  Hugging Face hub cache (downloaded there first when the hub is reachable and
  ``HF_HUB_OFFLINE`` is not set);
* neither: random initialisation.

:func:`check_encoder_weights` is what ``queryocc-cli`` runs before it instantiates the model or
reads any data: weights that cannot be loaded stop the run with one message naming the timm
model, the file expected and both ways to provide it. Random initialisation at a pretrained
learning rate (encoder lr <= :data:`PRETRAINED_ENCODER_LR`, the paper's 1e-6 for DINOv3) would
leave the backbone a random feature extractor for the whole run; it needs the explicit opt-in
``allow_random_init: true`` and is still warned about.

When a checkpoint provides every weight (``fit/test --ckpt_path``), or only the architecture
matters (``queryocc-bench model``, shape tests), :func:`skip_pretrained_weights` tells
:func:`~queryocc_pl.model.encoder.create_backbone` not to load pretrained weights at all, so
evaluating, resuming or benchmarking never needs the hub.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Final

from queryocc_pl.model.config import EncoderConfig

log = logging.getLogger(__name__)

#: Encoder learning rates at or below this are meant for a pretrained backbone.
PRETRAINED_ENCODER_LR: Final = 1e-5
#: The file names timm looks for in a hub repository, safetensors first.
HUB_WEIGHT_FILES: Final = ("model.safetensors", "pytorch_model.bin")

_FROM_CHECKPOINT: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "queryocc_skip_pretrained_weights", default=False
)


class EncoderWeightsError(RuntimeError):
    """The backbone's configured weights cannot be loaded, or random init was not opted into."""


@contextlib.contextmanager
def skip_pretrained_weights() -> Iterator[None]:
    """Inside this context backbones are built without pretrained weights (a checkpoint's
    state dict replaces every parameter right after, or the weights do not matter)."""
    token = _FROM_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _FROM_CHECKPOINT.reset(token)


def pretrained_weights_skipped() -> bool:
    """Whether :func:`skip_pretrained_weights` is active."""
    return _FROM_CHECKPOINT.get()


def timm_name_and_weights(config: EncoderConfig) -> tuple[str, bool, dict[str, str] | None]:
    """Resolve (timm model name, pretrained flag, ``pretrained_cfg_overlay``) from the config.

    Raises:
        FileNotFoundError: ``pretrained_file`` is set but is not a file.
    """
    if config.pretrained_file is not None:
        path = Path(config.pretrained_file).expanduser()
        if not path.is_file():
            raise FileNotFoundError(
                f"encoder.pretrained_file: checkpoint not found: {path} (expected a timm state "
                f"dict of {config.backbone!r})"
            )
        return config.backbone, True, {"file": str(path)}
    if isinstance(config.pretrained, str):
        tag = config.pretrained
        name = tag if "." in tag else f"{config.backbone.split('.')[0]}.{tag}"
        return name, True, None
    return config.backbone, bool(config.pretrained), None


def _how_to_provide(name: str, hub_id: str | None) -> str:
    architecture = name.split(".")[0]
    fetch = (
        f"`hf download {hub_id}` on a machine with network access (or copy its "
        "~/.cache/huggingface/hub folder here; HF_HOME moves it)"
        if hub_id
        else f"`python -c \"import timm; timm.create_model('{name}', pretrained=True)\"` with "
        "network access"
    )
    return (
        "Provide them in one of two ways:\n"
        f"  1. put them in the hub cache: {fetch}, and keep "
        "`model.init_args.network.encoder.pretrained: true`;\n"
        "  2. set `model.init_args.network.encoder.pretrained_file: /path/to/weights` to a local "
        f"timm checkpoint of {architecture} (.safetensors or .pth state dict).\n"
        "To train the backbone from random init instead (not the paper's recipe), set "
        "`pretrained: false`, raise `model.init_args.encoder_lr` above "
        f"{PRETRAINED_ENCODER_LR:g} or set `model.init_args.network.encoder.allow_random_init: true`."
    )


def _hub_file(hub_id: str, filenames: tuple[str, ...]) -> tuple[str | None, list[str]]:
    """The cached (or, online, downloaded) weight file of a hub repository, and what failed."""
    from huggingface_hub import hf_hub_download

    failures: list[str] = []
    for filename in filenames:
        try:
            return hf_hub_download(hub_id, filename), failures
        except Exception as err:  # LocalEntryNotFoundError, EntryNotFoundError, network errors
            failures.append(f"{hub_id}/{filename}: {type(err).__name__}")
    return None, failures


def locate_pretrained_weights(config: EncoderConfig) -> str | None:
    """The local file the backbone's weights will load from, or ``None`` for random init.

    Raises:
        EncoderWeightsError: the weights are configured but cannot be loaded (missing
            ``pretrained_file``, no hub cache entry while offline, unknown timm tag).
    """
    try:
        name, pretrained, overlay = timm_name_and_weights(config)
    except FileNotFoundError as err:
        raise EncoderWeightsError(
            f"encoder weights for timm model {config.backbone!r}: {err}.\n"
            + _how_to_provide(config.backbone, None)
        ) from None
    if overlay is not None:
        return overlay["file"]
    if not pretrained:
        return None
    import timm

    cfg = timm.models.get_pretrained_cfg(name)
    if cfg is None:
        raise EncoderWeightsError(
            f"encoder weights: timm knows no pretrained weights named {name!r} "
            f"(`timm.list_pretrained('{name.split('.')[0]}*')` lists them).\n"
            + _how_to_provide(name, None)
        )
    if cfg.hf_hub_id:
        hub_id = cfg.hf_hub_id.split("@")[0]
        filenames = (cfg.hf_hub_filename,) if cfg.hf_hub_filename else HUB_WEIGHT_FILES
        path, failures = _hub_file(hub_id, filenames)
        if path is not None:
            return path
        offline = _offline()
        raise EncoderWeightsError(
            f"encoder weights: the pretrained weights of timm model {name!r} could not be loaded: "
            f"expected {' or '.join(filenames)} of hub repository {hub_id!r} in the Hugging Face "
            f"cache ({_hub_cache_dir()}), found none"
            + (" and HF_HUB_OFFLINE=1 forbids downloading" if offline else "")
            + f" ({'; '.join(failures)}).\n"
            + _how_to_provide(name, hub_id)
        )
    if cfg.url:
        import torch

        cached = Path(torch.hub.get_dir()) / "checkpoints" / Path(cfg.url).name
        if cached.is_file():
            return str(cached)
        if _offline():
            raise EncoderWeightsError(
                f"encoder weights: the pretrained weights of timm model {name!r} are not in the "
                f"torch hub cache (expected {cached}) and the machine is offline.\n"
                + _how_to_provide(name, None)
            )
        return None  # timm downloads them from the URL
    raise EncoderWeightsError(
        f"encoder weights: timm model {name!r} has no downloadable weights.\n"
        + _how_to_provide(name, None)
    )


def _offline() -> bool:
    """``HF_HUB_OFFLINE`` as huggingface_hub itself reads it (what ``hf_hub_download`` obeys)."""
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


def _hub_cache_dir() -> str:
    from huggingface_hub import constants

    return str(constants.HF_HUB_CACHE)


def check_encoder_weights(config: EncoderConfig, encoder_lr: float) -> str | None:
    """What ``queryocc-cli`` checks before building a model: the configured weights load, and
    random init at a pretrained learning rate was opted into.

    Returns:
        The local weight file (``None`` for random init or a URL timm will download).

    Raises:
        EncoderWeightsError: with the message to show the user.
    """
    path = locate_pretrained_weights(config)
    pretrained = config.pretrained_file is not None or bool(config.pretrained)
    if not pretrained and encoder_lr <= PRETRAINED_ENCODER_LR:
        if not config.allow_random_init:
            raise EncoderWeightsError(
                f"encoder weights: timm model {config.backbone!r} would train from random init "
                f"at encoder_lr {encoder_lr:g}, a learning rate for pretrained weights (<= "
                f"{PRETRAINED_ENCODER_LR:g}): its features would stay random for the whole run.\n"
                + _how_to_provide(config.backbone, None)
            )
        log.warning(
            "encoder: %s trains from random init at encoder_lr %g (allow_random_init: true); "
            "the paper's recipe loads pretrained DINOv3 weights",
            config.backbone,
            encoder_lr,
        )
    return path
