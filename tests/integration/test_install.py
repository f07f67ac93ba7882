"""The installed package works outside a checkout: `libeamsnet --help` and the commands' help."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from helpers.paths import REPO


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory) -> Path:
    """A new venv with libeamsnet installed from a wheel built from this checkout (what ``pip install .``
    does). Its third-party dependencies are borrowed from this venv through a .pth file (the same
    versions; no download), but not libeamsnet itself: a .pth only adds a folder, the editable
    install's own .pth in that folder is not processed."""
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(REPO)],
        check=True,
        capture_output=True,
        text=True,
    )
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(
        subprocess.run(
            [str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    (site / "borrowed_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheel = next(wheels.glob("libeamsnet-*.whl"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(venv / "bin" / "python"),
            "install",
            "-q",
            "--no-deps",
            str(wheel),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return venv


def run_in(venv: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_installed_command_works_outside_the_checkout(fresh_venv, tmp_path):
    where = run_in(
        fresh_venv,
        str(fresh_venv / "bin" / "python"),
        "-c",
        "import libeamsnet; print(libeamsnet.__file__)",
        cwd=tmp_path,
    )
    assert where.returncode == 0, where.stderr
    assert str(fresh_venv) in where.stdout and str(REPO) not in where.stdout  # the installed copy, not the checkout
    top = run_in(fresh_venv, str(fresh_venv / "bin" / "libeamsnet"), "--help", cwd=tmp_path)
    assert top.returncode == 0, top.stderr
    for command in ("predict", "tune", "train", "promote", "export"):
        assert command in top.stdout
    for command, option in (("predict", "--input"), ("tune", "--trials"), ("train", "--pattern")):
        r = run_in(fresh_venv, str(fresh_venv / "bin" / "libeamsnet"), command, "--help", cwd=tmp_path)
        assert r.returncode == 0, f"libeamsnet {command} --help: {r.stderr}"
        assert option in r.stdout and r.stdout.startswith(f"usage: libeamsnet {command}")
    bad = run_in(fresh_venv, str(fresh_venv / "bin" / "libeamsnet"), "no-such-command", cwd=tmp_path)
    assert bad.returncode == 2 and "unknown command 'no-such-command'" in bad.stderr
