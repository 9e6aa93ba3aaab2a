"""Logging for the long-running commands: one flag, one format, to stderr."""

from __future__ import annotations

import argparse
import logging
import sys

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def add_log_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--log-level``."""
    parser.add_argument("--log-level", default="INFO", choices=LEVELS, help="log level")


def setup_logging(level: str) -> None:
    """Log to stderr with time, logger and level."""
    logging.basicConfig(
        level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr
    )
