"""The README and the shipped example files say what the code does."""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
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


@pytest.mark.process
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
    from flexbridge.common.messages import DIAGNOSTICS_COUNTERS as COUNTERS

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


@pytest.mark.process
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


PACKAGE_FOLDERS = ("common", "master", "slave", "console", "bridges", "learning", "demos", "tools")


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


# --- the docs' shell and Python snippets, run ---

MARK = re.compile(r"^\s*<!-- doc-test: (.+?) -->\s*$")
FENCE = re.compile(r"^(\s*)```(sh|python)\s*$")
KINDS = ("run", "each line", "each line beside a slave", "run with run.mcap")
"""What a snippet's mark may say, beside ``not here: <why>``:

* ``run``: the block runs as one bash script (``set -e``) and exits 0;
* ``each line``: each line runs and exits 0; a command that runs until it is stopped
  (:data:`UNTIL_STOPPED`) gets :data:`WATCH_S` seconds, then SIGINT (Ctrl-C), as its reader
  would, and must then end cleanly (exit 0);
* ``... beside a slave``: the same, with a simulated slave on the default endpoint;
* ``run with run.mcap``: a Python block, in a folder holding a ros2-profile recording.

Every snippet runs in a fresh folder holding a copy of ``docs/`` and ``deploy/``, with
this install's ``flexbridge`` first on the PATH, and must print no traceback.
"""


@dataclasses.dataclass(frozen=True)
class Snippet:
    page: str
    line: int
    lang: str
    mark: str
    body: str

    def __str__(self) -> str:
        return f"{self.page}:{self.line}"


def snippets() -> list[Snippet]:
    """Every sh and python block of README.md, deploy/README.md and docs/, with its mark."""
    pages = [
        ROOT / "README.md",
        ROOT / "deploy" / "README.md",
        *sorted((ROOT / "docs").glob("*.md")),
    ]
    found = []
    for page in pages:
        lines = page.read_text().split("\n")
        for i, line in enumerate(lines):
            fence = FENCE.match(line)
            if fence is None:
                continue
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip().startswith("```"))
            mark = MARK.match(lines[i - 1]) if i > 0 else None
            body = "\n".join(x[len(fence.group(1)) :] for x in lines[i + 1 : end])
            name = str(page.relative_to(ROOT))
            found.append(Snippet(name, i + 1, fence.group(2), mark.group(1) if mark else "", body))
    return found


def test_every_snippet_says_whether_it_runs_here() -> None:
    unmarked = [str(s) for s in snippets() if not s.mark]
    assert not unmarked, f"mark these (<!-- doc-test: ... --> above the fence): {unmarked}"
    for s in snippets():
        if s.mark.startswith("not here: "):
            assert len(s.mark) > len("not here: ") + 10, f"{s}: say why it cannot run here"
        else:
            assert s.mark in KINDS, f"{s}: {s.mark!r} is none of {KINDS}"
    assert sum(s.mark in KINDS for s in snippets()) >= 7  # the docs keep runnable examples


def _folder(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copytree(ROOT / "deploy", tmp_path / "deploy")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    env["PYTHONUNBUFFERED"] = "1"
    return tmp_path, env


def _lines(body: str) -> list[str]:
    """The commands of a block: its non-empty lines, comments dropped, continuations joined."""
    out: list[str] = []
    for raw in body.replace("\\\n", " ").split("\n"):
        line = raw.strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _slave(cwd: Path, env: dict[str, str]) -> subprocess.Popen[str]:
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", 7447)) == 0:
            pytest.fail("something already listens on 127.0.0.1:7447, the docs' default endpoint")
    slave = subprocess.Popen(
        [sys.executable, "-m", "flexbridge.tools", "slave"],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert slave.stdout is not None
    for line in slave.stdout:
        if "INIT -> IDLE" in line:
            return slave
    pytest.fail("the slave the snippet runs beside did not start")


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


UNTIL_STOPPED = ("slave", "master", "monitor", "record", "foxglove", "ros2", "router", "netem")
"""The commands that run until Ctrl-C (unless told --duration, --seconds or --layout)."""
WATCH_S = 5.0


def _until_stopped(line: str) -> bool:
    words = line.split()
    bounded = {"--duration", "--seconds", "--layout", "--recover"} & set(words)
    return len(words) > 1 and words[0] == "flexbridge" and words[1] in UNTIL_STOPPED and not bounded


def _up_then_interrupted(proc: subprocess.Popen[str]) -> str:
    """A command that runs until stopped: once it has said something (it is up) and run a
    second more, or after :data:`WATCH_S`, Ctrl-C; what it printed."""
    assert proc.stdout is not None
    said: list[str] = []
    first = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            said.append(line)
            first.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    if first.wait(WATCH_S):
        time.sleep(1.0)  # running, not merely started
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # Ctrl-C, as the reader would
    proc.wait(timeout=20)
    reader.join(timeout=5)
    return "".join(said)


def _each_line(s: Snippet, cwd: Path, env: dict[str, str]) -> None:
    for line in _lines(s.body):
        proc = subprocess.Popen(
            ["bash", "-c", f"exec {line}"],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        if _until_stopped(line):
            out = _up_then_interrupted(proc)
        else:
            out, _ = proc.communicate(timeout=90)
        assert proc.returncode == 0, f"{s}: {line}: exit {proc.returncode}\n{out[-2000:]}"
        assert "Traceback" not in out, f"{s}: {line}\n{out[-2000:]}"


RECORD = [sys.executable, "-m", "flexbridge.tools", "record", "run.mcap"]


def _recording(cwd: Path, env: dict[str, str]) -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    slave = subprocess.Popen(
        [sys.executable, "-m", "flexbridge.tools", "slave", "--listen", endpoint],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        done = subprocess.run(
            [*RECORD, "--profile", "ros2", "--duration", "2", "--connect", endpoint],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stdout + done.stderr
    finally:
        slave.send_signal(signal.SIGINT)
        slave.wait(timeout=15)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.process
@pytest.mark.parametrize("snippet", [s for s in snippets() if s.mark in KINDS], ids=str)
def test_the_docs_snippets_run(snippet: Snippet, tmp_path: Path) -> None:
    cwd, env = _folder(tmp_path)
    if snippet.mark == "run":
        done = subprocess.run(
            ["bash", "-e", "-c", snippet.body],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        out = done.stdout + done.stderr
        assert done.returncode == 0, f"{snippet}: exit {done.returncode}\n{out[-2000:]}"
        assert "Traceback" not in out, out[-2000:]
    elif snippet.mark == "run with run.mcap":
        _recording(cwd, env)
        done = subprocess.run(
            [sys.executable, "-c", snippet.body],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, f"{snippet}:\n{done.stderr[-2000:]}"
        assert "/flexbridge/lap1/measured_js" in done.stdout
        assert "np.float64" not in done.stdout  # plain numbers, as a reader expects
    elif snippet.mark.endswith("beside a slave"):
        slave = _slave(cwd, env)
        try:
            _each_line(snippet, cwd, env)
        finally:
            _stop(slave)
    else:
        _each_line(snippet, cwd, env)


def test_the_readme_synopsis_names_every_command() -> None:
    from flexbridge.tools.cli import SUBCOMMANDS

    synopsis = README[README.index("## Every command") :]
    synopsis = synopsis[: synopsis.index("\n## ", 1)]
    missing = [name for name in SUBCOMMANDS if f"flexbridge {name}" not in synopsis]
    assert not missing, f"add to README.md's synopsis: {missing}"
    first_screen = "\n".join(README.splitlines()[:12])
    assert "flexbridge teleoperates" in first_screen and "make demo" in first_screen


def test_the_readme_names_every_make_target() -> None:
    makefile = (ROOT / "Makefile").read_text()
    phony = re.search(r"^\.PHONY:(.*)$", makefile, re.M)
    assert phony is not None
    targets = set(phony.group(1).split()) - {"help"}
    missing = sorted(t for t in targets if f"`make {t}`" not in README)
    assert not missing, f"make targets the README does not name: {missing}"


def test_the_development_environment_is_pinned() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert "-c $(CONSTRAINTS)" in makefile
    pins = [
        line
        for line in (ROOT / "constraints.txt").read_text().splitlines()
        if line and not line.startswith("#")
    ]
    assert all(re.fullmatch(r"[A-Za-z0-9_.\-]+==[^=\s]+", line) for line in pins), pins
    names = {line.split("==")[0].lower().replace("_", "-") for line in pins}
    assert {"mypy", "ruff", "numpy", "eclipse-zenoh", "pytest"} <= names
