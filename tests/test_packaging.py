"""The installed distribution: every module imports, types ship, and the layering holds."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import flexbridge.common
import flexbridge.master
import flexbridge.slave

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = [flexbridge.common, flexbridge.master, flexbridge.slave]


def all_modules() -> list[str]:
    names: list[str] = []
    for pkg in PACKAGES:
        names.append(pkg.__name__)
        names += [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]
    return sorted(n for n in names if not n.endswith("__main__"))


def test_the_installed_copy_is_the_package_under_test() -> None:
    for pkg in PACKAGES:
        assert pkg.__file__ is not None
        assert "site-packages" in pkg.__file__ or "__editable__" in pkg.__file__, pkg.__file__


@pytest.mark.parametrize("name", all_modules())
def test_every_module_imports(name: str) -> None:
    importlib.import_module(name)


def test_every_package_folder_is_listed_and_typed() -> None:
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = set()
    for top in ("common", "master", "slave", "console", "bridges", "learning", "demos", "tools"):
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT).parts
            found.add("flexbridge." + ".".join(rel))
            assert (init.parent / "py.typed").exists(), f"{init.parent} has no py.typed"
    assert found == listed


APPLICATIONS = (
    "flexbridge.console",
    "flexbridge.bridges",
    "flexbridge.learning",
    "flexbridge.demos",
    "flexbridge.tools",
)
"""The application layers, lowest first."""


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize(
    ("folder", "forbidden"),
    [
        ("common", ("flexbridge.master", "flexbridge.slave", *APPLICATIONS)),
        ("master", ("flexbridge.slave", *APPLICATIONS)),
        ("slave", ("flexbridge.master", *APPLICATIONS)),
        ("console", APPLICATIONS[1:]),
        ("bridges", ("flexbridge.learning", "flexbridge.demos", "flexbridge.tools")),
        ("learning", ("flexbridge.bridges", "flexbridge.demos", "flexbridge.tools")),
        ("demos", ("flexbridge.tools",)),
    ],
)
def test_layering(folder: str, forbidden: tuple[str, ...]) -> None:
    for path in (ROOT / folder).rglob("*.py"):
        for name in _imports(path):
            assert not name.startswith(forbidden), f"{path} imports {name}"


def test_only_the_session_module_imports_zenoh() -> None:
    importers = sorted(
        str(p.relative_to(ROOT))
        for top in ("common", "master", "slave", "console", "bridges", "learning", "demos", "tools")
        for p in (ROOT / top).rglob("*.py")
        if any(n == "zenoh" or n.startswith("zenoh.") for n in _imports(p))
    )
    assert importers == ["common/session.py"]


@pytest.mark.process
def test_common_cli_loads_no_master_or_slave_code() -> None:
    code = (
        "import sys\n"
        "from flexbridge.tools.cli import main\n"
        "main(['kinematics', 'at', '1'])\n"
        "roles = ('flexbridge.master', 'flexbridge.slave')\n"
        "bad = [m for m in sys.modules if m.startswith(roles)]\n"
        "assert not bad, bad\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.process
@pytest.mark.parametrize("command", ["kinematics", "config", "router"])
def test_every_subcommand_has_help(command: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", command, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"flexbridge {command}" in proc.stdout


@pytest.mark.process
@pytest.mark.parametrize("sub", ["at", "inverse", "table", "plot", "validate", "synthesize"])
def test_every_kinematics_subcommand_has_help(sub: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", "kinematics", sub, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0 and "usage: flexbridge kinematics " + sub in proc.stdout


def test_top_level_help_and_unknown_command(capsys: pytest.CaptureFixture[str]) -> None:
    from flexbridge.tools.cli import SUBCOMMANDS, main

    assert main(["--help"]) == 0
    assert main(["frobnicate"]) == 2
    assert main([]) == 2
    for name, (function, _) in SUBCOMMANDS.items():  # each entry reaches its command's parser
        with pytest.raises(SystemExit) as done:
            function(["--help"], f"flexbridge {name}")
        assert done.value.code == 0, name
        assert f"usage: flexbridge {name}" in capsys.readouterr().out


@pytest.mark.process
def test_the_first_install_keeps_pips_output_aside_and_says_its_time_and_size() -> None:
    """``make venv`` prints two lines of its own; pip's and setuptools' go to a log."""
    done = subprocess.run(
        ["make", "-n", "venv", "VENV=/nonexistent/venv"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    recipe = done.stdout
    assert "> /nonexistent/venv/install.log 2>&1" in recipe
    assert "installed in" in recipe and "du -sm /nonexistent/venv" in recipe
    assert "cat /nonexistent/venv/install.log" in recipe  # a failed install shows it all
