"""The README and the shipped example files say what the code does."""

from __future__ import annotations

import dataclasses
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flexbridge.common.config import loads, to_toml
from flexbridge.master.config import MasterConfig
from flexbridge.slave.config import SlaveConfig

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = [README] + [p.read_text() for p in sorted((ROOT / "docs").glob("*.md"))]


def test_readme_opens_with_the_two_commands() -> None:
    first_block = re.search(r"```sh\n(.*?)```", README, re.S)
    assert first_block is not None
    assert README.index("```sh") < README.index("\n## ")
    assert first_block.group(1).split("\n")[:2] == ["make demo", "make test"]


def console_examples() -> list[tuple[str, str]]:
    """(command, expected output) for every ``$ flexbridge ...`` line of a console block.

    In the README and in every page of docs/.
    """
    examples = []
    for block in (b for text in DOCS for b in re.findall(r"```console\n(.*?)```", text, re.S)):
        lines = block.rstrip("\n").split("\n")
        for i, line in enumerate(lines):
            if line.startswith("$ flexbridge "):
                out = []
                for following in lines[i + 1 :]:
                    if following.startswith("$ "):
                        break
                    out.append(following)
                examples.append((line[2:], "\n".join(out)))
    return examples


@pytest.mark.parametrize(("command", "expected"), console_examples(), ids=lambda x: x[:50])
def test_readme_console_examples_are_true(command: str, expected: str, tmp_path: Path) -> None:
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    (tmp_path / "slave.toml").write_text("[watchdog]\ncommand_timeout_ms = -5\n")
    argv = shlex.split(command)
    exe = shutil.which("flexbridge", path=str(Path(sys.executable).parent))
    assert exe is not None
    proc = subprocess.run(
        [exe, *argv[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert (proc.stdout + proc.stderr).strip() == expected.strip()


@pytest.mark.parametrize(("schema", "name"), [(SlaveConfig, "slave"), (MasterConfig, "master")])
def test_deploy_examples_list_every_default(schema: type, name: str) -> None:
    text = (ROOT / "deploy" / f"{name}.example.toml").read_text()
    assert loads(schema, text) == schema()
    generated = to_toml(schema(), "x")
    assert text.split("\n", 1)[1] == generated.split("\n", 1)[1], (
        f"regenerate: flexbridge config show {name} > deploy/{name}.example.toml"
    )


def test_the_example_spacemouse_script_loads() -> None:
    from flexbridge.master.sim import load_script

    script = load_script(ROOT / "docs" / "examples" / "spacemouse_demo.toml")
    assert script.seconds > 10
    assert any(s.buttons == 1 for s in script.segments)  # it enables
    assert any(s.buttons == 2 for s in script.segments)  # and disables


def test_config_examples_in_the_docs_load() -> None:
    text = (ROOT / "docs" / "config.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert blocks
    for block in blocks:
        cfg = loads(SlaveConfig, block, label="docs/config.md")
        assert cfg.motors.boards == (0x10, 0x11)  # the paper's two-board build


def test_docs_name_every_diagnostics_counter() -> None:
    from flexbridge.slave.inbox import COUNTERS

    protocol = (ROOT / "docs" / "protocol.md").read_text()
    missing = [c for c in COUNTERS if f"`{c}`" not in protocol]
    assert not missing, f"docs/protocol.md does not describe counters {missing}"


def test_docs_name_every_fault_cause_and_payload() -> None:
    from flexbridge.common.messages import PAYLOADS
    from flexbridge.common.states import FaultCause

    protocol = (ROOT / "docs" / "protocol.md").read_text()
    for cause in FaultCause:
        assert f"`{cause.value}`" in protocol, cause
    for cls in PAYLOADS:
        assert f"`{cls.KEY}`" in protocol, cls.KEY
        for field in (f.name for f in dataclasses.fields(cls)):
            assert f"`{field}`" in protocol, f"{cls.KEY}.{field}"


ZENOH_FILES = {
    "slave": ["slave", "--config", "deploy/zenoh/slave.toml"],
    "master": ["master", "--config", "deploy/zenoh/master.toml"],
    "monitor": [
        "monitor",
        *("--id", "nurse", "--connect", "tls/pi.local:7447"),
        *("--certs", "/etc/flexbridge/certs", "--identity", "monitor.nurse"),
    ],
    "router": ["router", "--config", "deploy/zenoh/slave.toml", "--listen", "tls/0.0.0.0:7447"],
}
"""deploy/zenoh/<name>.json5 -> the ``flexbridge config zenoh`` arguments that make it."""


@pytest.mark.parametrize("name", sorted(ZENOH_FILES))
def test_the_shipped_zenoh_files_are_what_flexbridge_generates(name: str) -> None:
    import zenoh

    exe = shutil.which("flexbridge", path=str(Path(sys.executable).parent))
    assert exe is not None
    args = ZENOH_FILES[name]
    done = subprocess.run(
        [exe, "config", "zenoh", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    path = ROOT / "deploy" / "zenoh" / f"{name}.json5"
    assert path.read_text() == done.stdout, (
        f"regenerate: flexbridge config zenoh {shlex.join(args)} > deploy/zenoh/{name}.json5"
    )
    conf = zenoh.Config.from_file(str(path))  # Zenoh itself reads it
    if name in ("slave", "router"):
        assert '"deny"' in conf.get_json("access_control/default_permission")
    assert conf.get_json("transport/link/tls/enable_mtls") == "true"


def _slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


def test_every_link_in_the_docs_stays_in_the_repository_and_resolves() -> None:
    docs = sorted((ROOT / "docs").glob("*.md"))
    pages = [ROOT / "README.md", ROOT / "deploy" / "README.md", *docs]
    broken = []
    for page in pages:
        text = page.read_text()
        assert "../shared" not in text and "reference/" not in text, page
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+://", target) or target.startswith("mailto:"):
                continue
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists() or (ROOT.resolve() not in dest.parents and dest != ROOT):
                broken.append(f"{page.name}: {target}")
                continue
            if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{page.name}: {target} (no such heading)")
    assert not broken, broken


PACKAGE_FOLDERS = ("common", "master", "slave", "console", "tools")


def test_the_architectures_module_map_matches_the_tree() -> None:
    page = (ROOT / "docs" / "architecture.md").read_text()
    section = page.split("## Modules", 1)[1].split("\n## ", 1)[0]
    mapped = set(re.findall(r"^\| `([a-z0-9_/]+\.py)` \|", section, re.M))
    mentioned = set(re.findall(r"`([a-z0-9_/]+\.py)`", section))
    tree = {
        str(p.relative_to(ROOT))
        for top in PACKAGE_FOLDERS
        for p in (ROOT / top).rglob("*.py")
        if p.name != "__init__.py"
    }
    assert sorted(tree - mentioned) == [], "modules the map does not name"
    assert sorted(mapped - tree) == [], "modules the map names that do not exist"
