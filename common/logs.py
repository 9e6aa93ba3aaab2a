"""Logging for the long-running commands: one flag, one format, to stderr.

Under journald (stderr is its stream) each line starts with its syslog priority (``<3>``
for errors, so ``journalctl -p err`` shows every fault) and leaves the time to the journal.
``--log-level DEBUG`` turns on flexbridge's debug lines (Zenoh's own stay at warning).
"""

from __future__ import annotations

import argparse
import logging
import sys

from flexbridge.common.systemd import journal_prefix, under_journald

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def add_log_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--log-level``."""
    parser.add_argument("--log-level", default="INFO", choices=LEVELS, help="log level")


class JournalFormatter(logging.Formatter):
    """``<priority>logger LEVEL message``: journald reads the priority from the prefix."""

    def format(self, record: logging.LogRecord) -> str:
        """The line, each of its lines prefixed (a traceback keeps its priority)."""
        text = super().format(record)
        prefix = journal_prefix(record.levelno)
        return "\n".join(prefix + line for line in text.splitlines())


def setup_logging(level: str) -> None:
    """Log to stderr: with time, logger and level; under journald with priorities."""
    handler = logging.StreamHandler(sys.stderr)
    if under_journald():
        handler.setFormatter(JournalFormatter("%(name)s %(levelname)s %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.WARNING)  # other libraries' chatter stays at warning
    logging.getLogger("flexbridge").setLevel(level)
