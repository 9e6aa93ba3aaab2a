"""Every command, fed what a new user gets wrong: one clear line, the documented exit code.

Malformed, empty, binary, missing and out-of-range inputs for every command the README
lists. None of them may print a traceback. A bad value or file exits 2, a failure of the
machine exits 1, and an ineffective operation exits non-zero: ``record`` that heard
nothing exits 1, ``ctl`` that no slave answers exits 3. The commands run as the user runs
them, in processes, several at a time.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from flexbridge.demos.children import free_port

MCAP_MAGIC = b"\x89MCAP0\r\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    out = {
        "empty": d / "empty.mcap",
        "binary": d / "binary.bin",
        "truncated": d / "truncated.mcap",
        "text": d / "notes.txt",
        "dir": d / "adir",
        "bad_toml": d / "bad.toml",
        "bad_key_toml": d / "badkey.toml",
        "bad_json5": d / "bad.json5",
        "existing": d / "existing.mcap",
        "missing": d / "missing.file",
        "out": d / "fresh.mcap",
        "certs": d / "certs",
    }
    out["empty"].write_bytes(b"")
    out["binary"].write_bytes(bytes(range(256)) * 8)
    out["truncated"].write_bytes(MCAP_MAGIC + b"\x01\x02\x03")
    out["text"].write_text("hello\n")
    out["dir"].mkdir()
    out["bad_toml"].write_text("[watchdog\ncommand_timeout_ms = 5\n")
    out["bad_key_toml"].write_text("[watchdog]\ncomand_timeout_ms = 100\n")
    out["bad_json5"].write_text("{ this is not json5 ")
    out["existing"].write_bytes(MCAP_MAGIC)
    out["certs"].mkdir()
    return out


def _cases(f: dict[str, Path]) -> list[tuple[list[str], int]]:
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    return [
        (["frobnicate"], 2),
        (["monitr"], 2),
        # the model
        (["kinematics", "at", "abc"], 2),
        (["kinematics", "at", "--", "-100"], 2),
        (["kinematics", "at", "nan"], 2),
        (["kinematics", "inverse", "400"], 2),
        (["kinematics", "table", "--from", "3", "--to", "1", "--step", "0.5"], 2),
        (["kinematics", "table", "--from", "0", "--to", "1", "--step", "0"], 2),
        (["kinematics", "plot", "-o", str(f["text"])], 2),
        (["kinematics", "validate", str(f["binary"])], 2),
        (["kinematics", "validate", str(f["missing"])], 2),
        # configuration
        (["config", "show", "slave", "--config", str(f["missing"])], 2),
        (["config", "show", "slave", "--config", str(f["binary"])], 2),
        (["config", "show", "slave", "--config", str(f["bad_toml"])], 2),
        (["config", "show", "master", "--config", str(f["bad_key_toml"])], 2),
        (["config", "show", "slave", "--config", str(f["dir"])], 2),
        (["config", "zenoh", "slave", "--zenoh-config", str(f["bad_json5"])], 2),
        # the router and the slave
        (["router", "--listen", "nonsense"], 2),
        (["router", "--listen", "tcp/127.0.0.1:99999"], 2),
        (["router", "--listen", "tcp/0.0.0.0:7447"], 2),
        (["router", "--zenoh-config", str(f["bad_json5"])], 2),
        (["slave", "--config", str(f["missing"])], 2),
        (["slave", "--config", str(f["binary"])], 2),
        (["slave", "--hardware", "bogus"], 2),
        (["slave", "--listen", "tcp/0.0.0.0:1"], 2),
        (["slave", "--realtime-priority", "100"], 2),
        (["slave", "--zenoh-config", str(f["binary"])], 2),
        (["slave", "--certs", str(f["certs"])], 2),
        (["motoron", "scan", "--hardware", "sim", "--bus", "-1"], 2),
        (["sim", "status", "--socket", str(f["missing"])], 1),
        # the master
        (["master", "--input", f"sim:{f['binary']}"], 2),
        (["master", "--input", f"replay:{f['binary']}"], 2),
        (["master", "--input", f"sim:{f['missing']}"], 2),
        (["master", "--input", "joystick"], 2),
        (["master", "--id", "a/b"], 2),
        (["master", "--config", str(f["bad_toml"])], 2),
        (["spacemouse", "decode", "zz"], 2),
        (["spacemouse", "decode", "01", "--logical-max", "0"], 2),
        (["spacemouse", "decode", "01", "--logical-max", "-5"], 2),
        (["spacemouse", "record", str(f["existing"])], 2),
        # the console
        (["monitor", "--rate", "0"], 2),
        (["monitor", "--seconds", "-1"], 2),
        (["monitor", "--count", "0"], 2),
        (["monitor", "--zenoh-config", str(f["bad_json5"])], 2),
        (["monitor", "--connect", "nonsense"], 2),
        (["ctl", "bogus"], 2),
        (["ctl", "status", "--timeout", "-1"], 2),
        (["ctl", "reset", "--as", "a/b"], 2),
        (["ctl", "status", "--zenoh-config", str(f["bad_json5"])], 2),
        (["ctl", "status", "--certs", str(f["certs"])], 2),
        (["ctl", "estop", "--connect", nowhere, "--timeout", "0.5"], 3),
        (["record", str(f["out"]), "--duration", "nan"], 2),
        (["record", str(f["existing"]), "--duration", "1"], 2),
        (["record", str(f["out"]), "--zenoh-config", str(f["bad_json5"])], 2),
        (["record", str(f["out"]), "--profile", "ros3"], 2),
        (["record", str(f["out"]), "--connect", nowhere, "--duration", "0.5"], 1),
        (["plot", str(f["empty"]), "-o", "x.png"], 2),
        (["plot", str(f["binary"]), "-o", "x.png"], 2),
        (["plot", str(f["dir"]), "-o", "x.png"], 2),
        (["plot", str(f["missing"]), "-o", "x.png"], 2),
        (["plot", str(f["existing"]), "-o", "x.txt"], 2),
        (["replay", str(f["empty"])], 2),
        (["replay", str(f["binary"])], 2),
        (["replay", str(f["dir"])], 2),
        (["replay", str(f["missing"])], 2),
        (["replay", str(f["truncated"]), "--connect", nowhere], 1),
        (["replay", str(f["existing"]), "--speed", "0"], 2),
        (["replay", str(f["existing"]), "--zenoh-config", str(f["bad_json5"])], 2),
        (["demo", "--out", str(f["text"])], 2),
        (["demo", "--duration", "9"], 2),
        (["list", "--timeout", "0"], 2),
        (["list", "--connect", "nonsense"], 2),
        (["certs", "issue", "--dir", str(f["missing"]), "slave", "lap1"], 2),
        (["certs", "issue", "--dir", str(f["certs"]), "admin", "x"], 2),
        (["certs", "issue", "--dir", str(f["certs"]), "master", "a/b"], 2),
        (["certs", "list", "--dir", str(f["missing"])], 2),
        (["certs", "init", "--dir", str(f["text"])], 2),
        (["foxglove", "--listen", "nonsense"], 2),
        (["foxglove", "--listen", "0.0.0.0:8765"], 2),
        (["foxglove", "--seconds", "-1"], 2),
        (["ros2", "--namespace", ""], 2),
        (["ros2", "--instrument", "a/b"], 2),
        (["ros2", "--instrument", "lap1,lap2"], 2),
        (["ros2", "--inbound", "--max-age-ms", "0"], 2),
        (["ros2", "--inbound", "--max-age-ms", "nan"], 2),
        (["ros2", "--inbound", "--hold-ms", "50"], 2),
        (["ros2", "--inbound", "--id", "a/b"], 2),
        (["ros2", "--inbound", "--realtime-priority", "100"], 2),
        (["ros2", "--inbound", "--ros-connect", "tcp/10.1.2.3:7448"], 2),
        (["ros2", "--inbound", "--ros-connect", "nonsense"], 2),
        (["deploy", "unit", "slave", "--config", str(f["binary"])], 2),
        (["deploy", "unit", "slave", "--allow", "notacidr"], 2),
        (["deploy", "config", "slave", "--config", str(f["bad_toml"])], 2),
        (["doctor", "--role", "bogus"], 2),
        (["doctor", "--listen", "nonsense"], 2),
    ]


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(
        [sys.executable, "-m", "flexbridge.tools", *argv],
        capture_output=True,
        text=True,
        timeout=90,
        stdin=subprocess.DEVNULL,
        env=env,
    )


@pytest.mark.process
def test_no_command_answers_a_mistake_with_a_traceback(files: dict[str, Path]) -> None:
    cases = _cases(files)
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda case: _run(case[0]), cases))
    wrong = []
    for (argv, rc), done in zip(cases, results, strict=True):
        text = done.stdout + done.stderr
        if "Traceback" in text or done.returncode != rc:
            last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-3:]
            wrong.append(f"flexbridge {' '.join(argv)}: rc {done.returncode}, want {rc}: {last}")
        elif rc == 2 and not done.stderr.strip():
            wrong.append(f"flexbridge {' '.join(argv)}: rc 2 without a message")
    assert not wrong, "\n".join(wrong)
    assert not files["out"].exists()  # the recording that heard nothing was removed
