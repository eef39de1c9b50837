"""The library's layers and the ROS packages' use of it (docs/architecture.md).

What is validated and why: a maintainer must see the layers from the folders and be unable to
let them rot. ``lint-imports`` (import-linter, contracts in pyproject.toml) checks that each
layer imports only the layers below it, that no package or module takes part in an import cycle
at any depth, and that the library imports nothing of ROS; a copy of the library with one
upward import and one cycle added shows that the contracts can fail. The ROS packages import
only the library's public names (no ``_private`` module or name), and the third-party example
controller imports nothing of rvd at all (tests/test_example_pd.py).
"""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def lint(cwd: Path, pythonpath: str | None = None) -> subprocess.CompletedProcess:
    import os
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    return subprocess.run([str(LINT), "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_layer_contracts_hold():
    out = lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout and "3 kept" in out.stdout, out.stdout


def test_the_contracts_catch_an_upward_import_and_a_cycle(tmp_path):
    lib = tmp_path / "src" / "rvd"
    shutil.copytree(ROOT / "src" / "rvd", lib, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    text = (tmp_path / "pyproject.toml").read_text().replace('root_packages = ["rvd", "rvd_ros"]',
                                                             'root_packages = ["rvd"]')
    text = text.replace('ancestors = ["rvd", "rvd_ros"]', 'ancestors = ["rvd"]')
    (tmp_path / "pyproject.toml").write_text(text)
    with open(lib / "base" / "exitcodes.py", "a") as f:          # the lowest layer imports the top one
        f.write("\nfrom rvd.cli import helptext  # noqa\n")
    with open(lib / "sim" / "series.py", "a") as f:               # series <-> compiled: a cycle in sim
        f.write("\nfrom rvd.sim import compiled  # noqa\n")
    out = lint(tmp_path, pythonpath=str(tmp_path / "src"))
    assert out.returncode != 0, out.stdout
    assert "rvd.base.exitcodes -> rvd.cli.helptext" in out.stdout, out.stdout
    assert "No cycles are allowed in rvd.sim" in out.stdout and ".series -> .compiled" in out.stdout, out.stdout


def _rvd_imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "rvd":
            yield node.lineno, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "rvd":
                    yield node.lineno, a.name, []


def test_the_ros_packages_import_only_public_names_of_the_library():
    files = [p for p in (ROOT / "ros2_ws" / "src").rglob("*.py") if "rvd_example_pd" not in p.parts]
    assert len(files) > 15
    seen = 0
    for path in files:
        for line, module, names in _rvd_imports(path):
            seen += 1
            assert not any(part.startswith("_") for part in module.split(".")), f"{path}:{line}: {module}"
            assert not any(n.startswith("_") and n != "__version__" for n in names), f"{path}:{line}: {names}"
    assert seen > 50
