"""The README's two commands set up everything the suite uses: every external program a test starts comes
from the venv the Makefile builds (not from whatever the machine happens to have), the OS libraries for
offscreen rendering are the ones the Makefile installs, and CI runs nothing but ``make test``."""

from __future__ import annotations

import ast
import ctypes.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
# Every external program the suite starts, and how the suite finds it.
PROGRAMS = {"redis-server": "tests/redis_server.py", "ray": "tests/ray_head.py"}


@pytest.mark.parametrize("program", list(PROGRAMS))
def test_each_program_the_suite_starts_is_in_the_venv(program):
    binary = VENV_BIN / program
    assert binary.is_file(), f"{binary}: not installed by the Makefile's pip install"
    version = subprocess.run([str(binary), "--version"], capture_output=True, text=True, timeout=120)
    assert version.returncode == 0, version.stderr


def test_the_suite_starts_programs_only_from_the_venv():
    """Every ``subprocess`` call in tests/ starts ``sys.executable`` or a program of ``PROGRAMS`` from the
    venv's bin directory, never a bare name looked up on PATH."""
    from tests.redis_server import redis_server_binary

    assert redis_server_binary() == VENV_BIN / "redis-server"
    for helper in PROGRAMS.values():
        assert "shutil.which" not in (ROOT / helper).read_text(), helper
    bare = []
    for path in (ROOT / "tests").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", None) in ("Popen", "run", "check_output"):
                first = node.args[0] if node.args else None
                if isinstance(first, ast.List) and first.elts and isinstance(first.elts[0], ast.Constant):
                    bare.append(f"{path.relative_to(ROOT)}:{node.lineno}: {first.elts[0].value}")
    assert not bare, bare


def test_offscreen_rendering_libraries_are_there():
    """The Makefile's ``system-deps`` installs EGL and OSMesa; MuJoCo's offscreen renderer loads one of them."""
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"SYSTEM_LIBS := .*libegl1.*libosmesa6", makefile)
    assert re.search(r"^test: system-deps", makefile, re.M)
    assert ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")


def test_ci_runs_only_make_test():
    commands = [
        line.strip()
        for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert commands[-1] == "make test"
    assert not any(re.search(r"apt-get|pip install|brew ", c) for c in commands), commands
