"""Console scripts' logging: package messages reach stderr, once per DDP job."""

from __future__ import annotations

import logging

import pytest

from queryocc_pl.console import PACKAGE_LOGGER, configure_logging


@pytest.fixture(autouse=True)
def _restore_package_logger():
    """Leave the package logger as found: later tests in this worker rely on its defaults."""
    logger = logging.getLogger(PACKAGE_LOGGER)
    handlers, level = list(logger.handlers), logger.level
    yield
    logger.handlers[:] = handlers
    logger.setLevel(level)


def test_package_messages_reach_stderr_at_the_chosen_level(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    for key in ("RANK", "SLURM_PROCID", "LOCAL_RANK"):
        monkeypatch.delenv(key, raising=False)
    log = logging.getLogger("queryocc_pl.data.example")
    assert configure_logging() == logging.INFO
    log.info("mixture summary")
    log.debug("hidden detail")
    assert configure_logging(verbose=True) == logging.DEBUG  # replaces, not adds, the handler
    log.debug("shown detail")
    configure_logging(quiet=True)
    log.info("quiet info")
    log.warning("a warning")
    err = capsys.readouterr().err
    assert err.count("INFO queryocc_pl.data.example: mixture summary") == 1
    assert "hidden detail" not in err
    assert err.count("shown detail") == 1
    assert "quiet info" not in err
    assert "WARNING queryocc_pl.data.example: a warning" in err


def test_other_ranks_log_warnings_only(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RANK", "1")
    assert configure_logging(verbose=True) == logging.WARNING
    logging.getLogger("queryocc_pl.x").info("rank 1 info")
    assert "rank 1 info" not in capsys.readouterr().err


def test_only_the_console_command_configures_logging() -> None:
    """``main(argv)`` called in-process (e.g. by a test) leaves the
    caller's logging alone; the console command (argv None) configures it."""
    import argparse

    from queryocc_pl.console import configure_console_logging

    logger = logging.getLogger(PACKAGE_LOGGER)
    configure_logging(quiet=True)
    args = argparse.Namespace(verbose=True, quiet=False)
    configure_console_logging(args, ["--out", "x"])
    assert logger.level == logging.WARNING
    configure_console_logging(args, None)
    assert logger.level == logging.DEBUG
