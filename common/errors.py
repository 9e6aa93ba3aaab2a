"""The root of flexbridge's errors, and the errors every layer shares.

Every class also subclasses the builtin it refines, so callers may catch either. A side's
own errors live with it and subclass :class:`FlexbridgeError` (the Motoron boards':
``flexbridge.slave.motoron.errors``).
"""

from __future__ import annotations


class FlexbridgeError(Exception):
    """Base class of every error flexbridge raises on purpose."""


class ProtocolError(FlexbridgeError, ValueError):
    """A payload that is not a valid message of the wire contract.

    Receivers drop such a payload and count it; it never causes motion.
    """


class ConfigError(FlexbridgeError, ValueError):
    """A configuration file, key or value that cannot be used."""


class ModelRangeError(FlexbridgeError, ValueError):
    """An input outside the range where a kinematic model is defined."""


class SessionError(FlexbridgeError, OSError):
    """A Zenoh session that could not be opened (an endpoint in use, unreachable, ...)."""


class MissingExtraError(ConfigError):
    """A command needs an optional dependency that is not installed (the message says which)."""


class IdentityInUseError(FlexbridgeError, RuntimeError):
    """An id that a live process already holds (a master, a slave for one instrument)."""
