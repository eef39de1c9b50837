"""Compiled kernels are never loaded stale: numba's cache directory is named by the library's source."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

from rvd.base import numba_cache

SRC = Path(numba_cache.__file__).resolve().parents[1]


def test_a_change_in_any_module_names_another_cache(tmp_path):
    copy = tmp_path / "rvd"
    shutil.copytree(SRC, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = numba_cache.source_digest(copy)
    assert before == numba_cache.source_digest(SRC)
    callee = copy / "control" / "rbfnn.py"                 # a callee of the compiled kernel, not its own file
    callee.write_text(callee.read_text() + "\n# changed\n")
    assert numba_cache.source_digest(copy) != before


def test_every_process_of_the_library_uses_the_digest_and_the_user_wins(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    code = "import rvd, os, numba.core.config as c; print(os.environ['NUMBA_CACHE_DIR']); print(c.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    expected = str(tmp_path / "rvd" / "numba" / numba_cache.source_digest())
    assert out.stdout.split() == [expected, expected]
    # numba imported first: the setting still reaches it
    code = "import numba.core.config as c, rvd; print(c.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", "import rvd, os; print(os.environ['NUMBA_CACHE_DIR'])"], env=env,
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "mine")


def test_an_unwritable_cache_home_leaves_numba_its_default(tmp_path):
    home = tmp_path / "ro"
    home.write_text("a file, not a directory")           # nothing can be made under it, even as root
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(home)
    out = subprocess.run([sys.executable, "-c", "import rvd, os; print(os.environ.get('NUMBA_CACHE_DIR', 'unset'))"],
                         env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "unset", out.stderr
