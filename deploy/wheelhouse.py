"""``make wheelhouse``: one archive to install flexbridge with no network, then proof that it does.

It builds the flexbridge wheel, downloads every dependency as a wheel for two targets,
and packs them into ``out/flexbridge-wheelhouse.tar.gz``:

* ``pi``: the Raspberry Pi 5 (manylinux aarch64, CPython 3.11), ``flexbridge[pi]``;
* ``workstation``: a Linux x86_64 workstation (CPython 3.11),
  ``flexbridge[master,bridges,plot]``.

Then it checks both without the package index. The pi set is resolved for its platform
with ``pip install --no-index --dry-run``. The workstation set, where this machine is that
target, is installed into a fresh venv with ``pip install --no-index``, and ``flexbridge``
runs from it. deploy/README.md installs from the archive on the Pi.
"""

from __future__ import annotations

import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {
    "pi": (
        ["manylinux_2_28_aarch64", "manylinux_2_17_aarch64", "manylinux2014_aarch64"],
        "pi",
    ),
    "workstation": (
        ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
        "master,bridges,plot",
    ),
}
PY = "3.11"


def pip(*args: str) -> None:
    """Run pip with this interpreter; stop at the first failure."""
    subprocess.run([sys.executable, "-m", "pip", *args], check=True)


def build(out: Path) -> Path:
    """The wheelhouse folder, every target filled; returns the archive's path."""
    house = out / "wheelhouse"
    shutil.rmtree(house, ignore_errors=True)
    pip("wheel", "--quiet", "--no-deps", "-w", str(house / "flexbridge"), str(ROOT))
    (wheel,) = (house / "flexbridge").glob("flexbridge-*.whl")
    for name, (platforms, extras) in TARGETS.items():
        dest = house / name
        plat = [a for p in platforms for a in ("--platform", p)]
        pip(
            "download",
            "--quiet",
            "--dest",
            str(dest),
            "--only-binary=:all:",
            *plat,
            "--python-version",
            PY,
            "--implementation",
            "cp",
            f"{wheel}[{extras}]",
        )
        size = sum(f.stat().st_size for f in dest.iterdir()) / 1e6
        print(f"{name}: {len(list(dest.iterdir()))} wheels, {size:.1f} MB")
    shutil.rmtree(house / "flexbridge")
    archive = out / "flexbridge-wheelhouse.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(house, arcname="wheelhouse")
    print(f"wrote {archive} ({archive.stat().st_size / 1e6:.1f} MB)")
    return archive


def verify(out: Path) -> None:
    """Install from the wheelhouse with the package index switched off."""
    house = out / "wheelhouse"
    platforms, extras = TARGETS["pi"]
    with tempfile.TemporaryDirectory() as tmp:
        pip(
            "install",
            "--quiet",
            "--no-index",
            "--find-links",
            str(house / "pi"),
            "--dry-run",
            "--only-binary=:all:",
            *[a for p in platforms for a in ("--platform", p)],
            "--python-version",
            PY,
            "--implementation",
            "cp",
            "--target",
            tmp,
            f"flexbridge[{extras}]",
        )
    print("pi: resolves completely from the wheelhouse (--no-index)")
    here = platform.machine() == "x86_64" and sys.version_info[:2] == (3, 11)
    if not here:
        print("workstation: not this machine's platform; resolved only")
        return
    with tempfile.TemporaryDirectory() as tmp:
        venv = Path(tmp) / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        py = str(venv / "bin" / "python")
        subprocess.run(
            [
                py,
                "-m",
                "pip",
                "install",
                "--quiet",
                "--no-index",
                "--find-links",
                str(house / "workstation"),
                f"flexbridge[{TARGETS['workstation'][1]}]",
            ],
            check=True,
        )
        exe = str(venv / "bin" / "flexbridge")
        version = subprocess.run([exe, "--version"], capture_output=True, text=True, check=True)
        subprocess.run([exe, "kinematics", "at", "2"], capture_output=True, check=True)
        udev = subprocess.run([exe, "deploy", "udev"], capture_output=True, text=True, check=True)
        if "hidraw" not in udev.stdout:
            raise SystemExit("the installed flexbridge printed no udev rule")
        docs = venv / "share" / "flexbridge" / "docs" / "slave.md"
        if not docs.is_file():
            raise SystemExit(f"{docs}: missing; the unit's Documentation= would point nowhere")
        print(f"workstation: installed with --no-index into a fresh venv: {version.stdout.strip()}")


def main() -> int:
    """Build, pack, verify."""
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    build(out)
    verify(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
