"""Shared test helpers: free loopback ports and Zenoh settings that reach only them."""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import settings

from flexbridge.common.config import ZenohSettings
from tests.processes import Proc


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def loopback_endpoint() -> str:
    """A fresh ``tcp/127.0.0.1:<port>`` endpoint, so parallel tests never collide."""
    return f"tcp/127.0.0.1:{free_port()}"


def listener(endpoint: str, mode: str = "peer") -> ZenohSettings:
    """Settings for a session that listens on ``endpoint`` only, multicast off."""
    return ZenohSettings(mode=mode, listen=(endpoint,), lease_ms=1000)


def connector(endpoint: str, mode: str = "peer") -> ZenohSettings:
    """Settings for a session that connects to ``endpoint`` only, multicast off."""
    return ZenohSettings(mode=mode, connect=(endpoint,), lease_ms=1000)


def has_subscribers(publisher: Any) -> bool:
    """Whether any subscriber matches ``publisher``.

    The zenoh 1.10 stub types ``matching_status`` as a bool; at run time it is a
    ``MatchingStatus`` with a ``matching`` attribute. This reads either.
    """
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))


# Property tests never time themselves (a shared CI machine is noisy) and, under CI, draw
# the same examples every run so that a failure reproduces.
settings.register_profile("default", deadline=None)
settings.register_profile("ci", deadline=None, derandomize=True, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "default")


@pytest.fixture
def procs() -> Iterator[Callable[[list[str]], Proc]]:
    """Start child processes; every one still running is killed at teardown."""
    started: list[Proc] = []

    def start(args: list[str]) -> Proc:
        proc = Proc(args)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.kill()
        proc.p.wait(timeout=10)


def pytest_ignore_collect(collection_path: Any, config: pytest.Config) -> bool | None:
    """``tests/lerobot`` runs in LeRobot's own environment only (``make lerobot``)."""
    if collection_path.name == "lerobot" and collection_path.parent.name == "tests":
        import importlib.util

        return importlib.util.find_spec("lerobot") is None
    return None
