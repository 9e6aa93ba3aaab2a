"""Shared test helpers: free loopback ports and Zenoh settings that reach only them."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hypothesis import settings

from flexbridge.common.config import ZenohSettings
from flexbridge.demos.children import free_port
from tests.processes import Proc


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


CHILD_LINES_ON_FAILURE = 60
"""How many of each child's last output lines a failed test prints (its cause is there)."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    """Keep each phase's report on the test, for fixtures that explain a failure."""
    report = yield
    setattr(item, f"report_{report.when}", report)
    return report


@pytest.fixture
def procs(request: pytest.FixtureRequest) -> Iterator[Callable[[list[str]], Proc]]:
    """Start child processes; every one still running is killed at teardown.

    When the test failed, each child's last lines are printed (shown with the failure): a
    slave's named fault, a traceback in a bridge.
    """
    started: list[Proc] = []

    def start(args: list[str]) -> Proc:
        proc = Proc(args)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.kill()
        proc.p.wait(timeout=10)
    report = getattr(request.node, "report_call", None)
    if report is not None and report.failed:
        for proc in started:
            last = proc.output().splitlines()[-CHILD_LINES_ON_FAILURE:]
            print(f"--- {' '.join(proc.args[:6])} ... (its last {len(last)} lines)")
            print("\n".join(last))


def pytest_ignore_collect(collection_path: Any, config: pytest.Config) -> bool | None:
    """``tests/lerobot`` runs in LeRobot's own environment only (``make lerobot``)."""
    if collection_path.name == "lerobot" and collection_path.parent.name == "tests":
        import importlib.util

        return importlib.util.find_spec("lerobot") is None
    return None


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that uses the ``procs`` fixture starts processes: it is marked ``process``."""
    for item in items:
        if "procs" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.process)


_POPEN_INIT = subprocess.Popen.__init__


@pytest.fixture(autouse=True)
def _processes_are_marked(request: pytest.FixtureRequest) -> Iterator[None]:
    """Only a test marked ``process`` may start a program of ours (Python, ``flexbridge``),
    so ``-m "not process"`` runs none; a library's own helper (``ldconfig -p``) may run."""
    if request.node.get_closest_marker("process") is not None:
        yield
        return

    def guarded(self: Any, args: Any, *rest: Any, **kwargs: Any) -> None:
        program = str(args[0] if isinstance(args, list | tuple) else str(args).split()[0])
        name = os.path.basename(program)
        if program == sys.executable or name.startswith("python") or name == "flexbridge":
            raise RuntimeError(
                f"{request.node.nodeid} starts a process ({args!r}) but is not marked "
                "process: mark it @pytest.mark.process (the fast unit suite runs without them)"
            )
        _POPEN_INIT(self, args, *rest, **kwargs)

    subprocess.Popen.__init__ = guarded  # type: ignore[method-assign]
    try:
        yield
    finally:
        subprocess.Popen.__init__ = _POPEN_INIT  # type: ignore[method-assign]
