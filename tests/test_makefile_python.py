"""The Makefile's choice of Python (``make test PYTHON=python3.10``): it refuses a PYTHON that is
missing or older than 3.10 with one line saying what to pass, and a venv without pip (Ubuntu's
python3.10 without the python3.10-venv package leaves one) is never reused.

Stand-in interpreters (shell scripts) play the Pythons, so nothing is installed: every case stops
before pip. ``VENV`` is set to a temporary folder on the command line, so the checkout's own .venv
is not touched.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")


@pytest.fixture(autouse=True)
def _libusb_present():
    # the recipe's first step installs libusb with apt-get when it is missing: never from a test
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    if "libusb-1.0.so" not in out:
        pytest.skip("libusb-1.0 is missing: make setup would apt-get it")


def _fake(tmp_path: Path, name: str, body: str) -> Path:
    p = tmp_path / name
    p.write_text("#!/bin/sh\n" + body)
    p.chmod(0o755)
    return p


def _make(venv: Path, python: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-s", "-C", str(ROOT), "setup", f"PYTHON={python}", f"VENV={venv}"],
                          capture_output=True, text=True, timeout=60)


def test_a_missing_python_is_named(tmp_path):
    venv = tmp_path / "venv"
    r = _make(venv, "no-such-python3.10")
    assert r.returncode != 0
    assert "PYTHON=no-such-python3.10 not found: run make with PYTHON=python3.10" in r.stdout, r.stdout + r.stderr
    assert not venv.exists()


def test_a_python_older_than_3_10_is_refused_with_its_version(tmp_path):
    venv = tmp_path / "venv"
    # answers --version like Python 3.8 and fails the `sys.version_info < (3, 10)` check
    old = _fake(tmp_path, "python3.8", 'case "$1" in --version) echo "Python 3.8.10";; *) exit 1;; esac\n')
    r = _make(venv, str(old))
    assert r.returncode != 0
    assert f"feelit needs Python >= 3.10; PYTHON={old} is Python 3.8.10" in r.stdout, r.stdout + r.stderr
    assert not venv.exists()


def test_a_venv_without_pip_is_not_reused_and_the_venv_package_is_named(tmp_path):
    venv = tmp_path / "venv"
    # a left-over venv of an earlier failed attempt: bin/python, no pip
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "python").write_text("#!/bin/sh\nexit 1\n")
    (venv / "bin" / "python").chmod(0o755)
    # Ubuntu's python3.10 without python3.10-venv: passes the version check, prints minor 10, and
    # `-m venv DIR` leaves DIR/bin/python without pip and fails
    py = _fake(tmp_path, "python3.10", 'if [ "$1" = -m ]; then mkdir -p "$3/bin"; : > "$3/bin/python"; '
                                       'echo "ensurepip is not available" >&2; exit 1; fi\n'
                                       'case "$2" in *print*) echo 10;; esac\nexit 0\n')
    r = _make(venv, str(py))
    assert r.returncode != 0
    assert "-m venv failed; on Debian/Ubuntu install its venv package: 'sudo apt-get install python3.10-venv'" \
        in r.stdout, r.stdout + r.stderr
    assert "No module named pip" not in r.stdout + r.stderr
    assert not venv.exists()  # removed, so the next make starts clean
