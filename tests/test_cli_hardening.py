"""The command line and the configuration files are hostile input (issue: hardening).

Every bad file, option or value gives one line naming the problem and exit code 2, never a
traceback, a hang or a silent default; Ctrl-C gives 130 at any phase (venv set-up, colcon
build, start-up) with no traceback and no path of a bag that was not written.
"""
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ros_harness import cli_env

from rvd.base import exitcodes
from rvd.cli import sim
from rvd.system import cli as system_cli

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
SCEN = "/**:\n  ros__parameters:\n    scenario:\n"

# (file name, content (bytes or text; None: not created), what the one-line refusal must name)
BAD_FILES = [
    ("missing.yaml", None, "no such file"),
    ("adir", "<dir>", "is a directory"),
    ("binary.yaml", b"\x00\x01\xff\xfe\x89PNG binary", "binary data"),
    ("list.yaml", "- a\n- b\n", "got list"),
    ("string.yaml", '"just a string"\n', "got str"),
    ("empty.yaml", "", "empty file"),
    ("scenario_list.yaml", "/**:\n  ros__parameters:\n    scenario: [1, 2]\n", "/**.scenario: expected a mapping"),
    ("params_string.yaml", "/**:\n  ros__parameters: hello\n", "ros__parameters: expected a mapping"),
    ("deep.yaml", SCEN + "      x: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    ("dotted_conflict.yaml", "/**:\n  ros__parameters:\n    scenario.timing.duration_s: 5.0\n"
                             "    scenario:\n      timing: {duration_s: 6.0}\n", "given twice"),
    ("dotted_vs_section.yaml", "/**:\n  ros__parameters:\n    scenario.timing: 5.0\n"
                               "    scenario:\n      timing: {duration_s: 6.0}\n", "both as a value and as a section"),
    ("toplevel_typo.yaml", "scenaro:\n  timing: {duration_s: 5}\n", "'scenaro'"),
    ("wildcard_typo.yaml", "/**:\n  ros__parameters:\n    scenaro:\n      timing: {duration_s: 5}\n",
     "did you mean 'scenario'"),
    ("nested_typo.yaml", SCEN + "      timing: {duration: 5}\n", "scenario.timing.duration"),
    ("huge_network.yaml", SCEN + "      network: {nodes: 1000000}\n", "more than 1 h"),
    ("tiny_step.yaml", SCEN + "      timing: {plant_step_s: 1.0e-9}\n", "more than 1 h"),
    ("huge_duration.yaml", SCEN + "      timing: {duration_s: 1.0e9}\n", "at most 4 GB"),
    ("short_duration.yaml", SCEN + "      timing: {duration_s: 0.05}\n", "shorter than one control period"),
    ("nan_duration.yaml", SCEN + "      timing: {duration_s: .nan}\n", "must be finite"),
    ("string_number.yaml", SCEN + "      spacecraft: {mass_kg: heavy}\n", "scenario.spacecraft.mass_kg"),
    ("bad_node_value.yaml", SCEN + "      timing: {duration_s: 5.0}\nplant_sim:\n  ros__parameters:\n"
                            "    mode: lockstpe\n", "plant_sim: mode"),
    ("bad_node_name.yaml", SCEN + "      timing: {duration_s: 5.0}\nplant_simm:\n  ros__parameters:\n"
                           "    mode: lockstep\n", "did you mean 'plant_sim'"),
    ("unknown_node_param.yaml", SCEN + "      timing: {duration_s: 5.0}\nstate_estimator:\n  ros__parameters:\n"
                                "    estimator: {position_noise: 0.1}\n", "estimator.position_noise"),
]


def _make(tmp_path: Path, name: str, content) -> Path:
    p = tmp_path / name
    if content == "<dir>":
        p.mkdir()
    elif isinstance(content, bytes):
        p.write_bytes(content)
    elif content is not None:
        p.write_text(content)
    return p


def _one_line_refusal(code: int, err: str, needle: str) -> None:
    assert code == exitcodes.USAGE, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], err


@pytest.mark.parametrize("name,content,needle", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_rvd_sim_refuses_every_bad_file_in_one_line(tmp_path, capsys, monkeypatch, name, content, needle):
    path = _make(tmp_path, name, content)
    computed = []
    monkeypatch.setattr(sim, "run_closed_loop", lambda *a, **k: computed.append(a))   # a refusal comes before
    monkeypatch.setattr(sim, "run_compiled", lambda *a, **k: computed.append(a))      # any computing
    code = sim.main(["--config", str(path), "--json", str(tmp_path / "m.json")])
    err = capsys.readouterr().err
    _one_line_refusal(code, err, needle)
    assert not computed, "rvd-sim computed before refusing the file"
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("duration,needle", [
    ("0", "must be > 0"), ("-1", "must be > 0"), ("0.05", "shorter than one control period"),
    ("0.15", "whole number of control periods"), ("nan", "must be finite"), ("inf", "must be finite"),
    ("1e9", "at most 4 GB"),
])
def test_rvd_sim_refuses_bad_durations(capsys, duration, needle):
    code = sim.main(["--duration", duration])
    _one_line_refusal(code, capsys.readouterr().err, needle)


def test_rvd_sim_refuses_a_duration_that_is_no_number(capsys):
    with pytest.raises(SystemExit) as exc:                          # argparse: usage and one error line
        sim.main(["--duration", "soon"])
    err = capsys.readouterr().err
    assert exc.value.code == exitcodes.USAGE and "invalid float value: 'soon'" in err and "Traceback" not in err


def test_yaml_1_2_numbers_are_numbers_and_the_run_happens(tmp_path, capsys):
    path = tmp_path / "sci.yaml"
    path.write_text(SCEN + "      timing: {duration_s: 2e1}\n      spacecraft: {mass_kg: 6.0e1}\n")
    code = sim.main(["--config", str(path), "--json", str(tmp_path / "m.json")])
    assert code == exitcodes.OK, capsys.readouterr().err
    assert (tmp_path / "m.json").exists()


def test_an_estimated_hour_long_run_needs_force(tmp_path):
    from rvd.params import budget
    from rvd.params.scenario import ConfigError, load_scenario

    cfg = load_scenario(None, network={"nodes": 1_000_000})
    with pytest.raises(ConfigError, match="give --force"):
        budget.check(cfg)
    budget.check(cfg, force=True)                                  # the user insisted: allowed


# --- demo.sh: refused before anything is built or started -------------------------------------

DEMO_CASES = [
    (["--domain-id", "500"], "ROS_DOMAIN_ID 500: must be in 0..232"),
    (["--domain-id", "-3"], "ROS_DOMAIN_ID -3: must be in 0..232"),
    (["--domain-id", "abc"], "not an integer"),
    (["--duration", "0"], "must be > 0"),
    (["--duration", "0.01"], "shorter than one control period"),
    (["--estimator", "bogus=1"], "'bogus=1': expected NAME=VALUE"),
    (["--estimator", "position_noise_m=abc"], "estimator.position_noise_m"),
    (["--estimator", "position_bias_m=[1,2]"], "estimator.position_bias_m: expected 3 values, got 2"),
    (["--estimator", "delay_s=-1"], "estimator.delay_s"),
    (["--watchdog-periods", "0"], "watchdog_periods"),
    (["--speed-factor", "0"], "--speed-factor must be > 0"),
    (["--lockstep-timeout", "-1"], "--lockstep-timeout must be > 0"),
    (["--controller-node", "1bad"], "not ROS node names"),
    (["--timeout", "0"], "--timeout must be > 0"),
]


@pytest.mark.parametrize("argv,needle", DEMO_CASES, ids=[" ".join(c[0]) for c in DEMO_CASES])
def test_demo_refuses_bad_options_before_building(tmp_path, capsys, argv, needle):
    base = tmp_path / "ws"                                        # a build would create it
    code = system_cli.main(argv + ["--workspace-base", str(base), "--out", str(tmp_path / "run")])
    _one_line_refusal(code, capsys.readouterr().err, needle)
    assert not base.exists() and not (tmp_path / "run").exists()


@pytest.mark.parametrize("name,content,needle", [c for c in BAD_FILES if c[0] in (
    "missing.yaml", "binary.yaml", "toplevel_typo.yaml", "dotted_conflict.yaml", "bad_node_value.yaml",
    "huge_network.yaml")])
def test_demo_refuses_bad_files_before_building(tmp_path, capsys, name, content, needle):
    path = _make(tmp_path, name, content)
    base = tmp_path / "ws"
    code = system_cli.main(["--config", str(path), "--workspace-base", str(base), "--out", str(tmp_path / "run")])
    _one_line_refusal(code, capsys.readouterr().err, needle)
    assert not base.exists()


def test_demo_sh_passes_the_exit_code_through(tmp_path):
    """The shell entry point (what the README runs) exits 2 as the Python command does."""
    out = subprocess.run([str(ROOT / "scripts" / "demo.sh"), "--domain-id", "-3"], capture_output=True, text=True,
                         env=cli_env(), timeout=300)
    assert out.returncode == exitcodes.USAGE and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("demo.sh: invalid configuration: ROS_DOMAIN_ID -3")


# --- Ctrl-C at every phase ---------------------------------------------------------------------

def _interrupt_when(cmd, env, seen, timeout=120, cwd=None):
    """Start ``cmd``, SIGINT it once its stderr matches ``seen``; (exit code, all of its output)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd,
                            start_new_session=True)
    lines = []
    deadline = time.monotonic() + timeout
    try:
        for line in proc.stdout:
            lines.append(line)
            if re.search(seen, line):
                os.killpg(proc.pid, signal.SIGINT)             # as the terminal sends it: the whole group
                break
            assert time.monotonic() < deadline, "".join(lines)
        rest, _ = proc.communicate(timeout=60)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, "".join(lines)


def _bag_lines_are_true(output: str) -> None:
    """Every bag the output names exists and is finalized."""
    for path in re.findall(r"bag:? (\S+)", output):
        p = Path(path.rstrip(";)"))
        assert (p / "metadata.yaml").exists(), f"the output names a bag that was not written: {path}\n{output}"


@pytest.mark.ros
def test_ctrl_c_during_the_colcon_build_exits_130(tmp_path):
    base = tmp_path / "ws"                                         # a fresh workspace: the build runs
    cmd = [PY, "-m", "rvd.system.cli", "--duration", "5", "--workspace-base", str(base),
           "--out", str(tmp_path / "run")]
    code, output = _interrupt_when(cmd, cli_env(), r"\[colcon\] Starting")
    assert code == exitcodes.INTERRUPTED, output
    assert "Traceback" not in output and "Exception ignored" not in output and "interrupted" in output, output
    _bag_lines_are_true(output)
    assert not (base / "install" / ".rvd_ros_built").exists()         # an interrupted build is not marked built
    time.sleep(0.5)
    left = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _cmdline_has(p, str(base))]
    assert not left, "colcon left running after Ctrl-C"


def _cmdline_has(proc_dir: Path, text: str) -> bool:
    try:
        return text in (proc_dir / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return False


@pytest.mark.ros
def test_ctrl_c_during_start_up_exits_130_and_names_no_missing_bag(workspace, tmp_path):
    out = tmp_path / "run"
    cmd = [PY, "-m", "rvd.system.cli", "--duration", "30", "--out", str(out),
           "--workspace-base", str(workspace.install.parent)]
    code, output = _interrupt_when(cmd, cli_env(), r"on ROS_DOMAIN_ID=\d+")    # the nodes are being started
    assert code == exitcodes.INTERRUPTED, output
    assert "Traceback" not in output and "Exception ignored" not in output, output
    _bag_lines_are_true(output)


def test_ctrl_c_during_the_venv_set_up_exits_130_and_marks_nothing_installed(tmp_path):
    venv = tmp_path / "venv"
    script = f"source {ROOT / 'scripts' / '_env.sh'}; echo set-up-finished"
    env = {**os.environ, "RVD_VENV": str(venv)}
    code, output = _interrupt_when(["bash", "-c", script], env, r"set-up \(\d+ s\): (upgrading pip|installing)",
                                   timeout=180)
    assert code == exitcodes.INTERRUPTED, output
    assert "interrupted: nothing is marked installed" in output and "set-up-finished" not in output, output
    assert "Traceback" not in output and "ModuleNotFoundError" not in output, output
    assert not (venv / ".rvd-installed").exists()
    left = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _cmdline_has(p, str(venv))]
    assert not left, "pip left running after Ctrl-C"


@pytest.mark.parametrize("ignores,ended_by", [((), signal.SIGINT), (("SIGINT",), signal.SIGTERM),
                                               (("SIGINT", "SIGTERM"), signal.SIGKILL)])
def test_an_interrupted_build_that_lingers_is_stopped(monkeypatch, ignores, ended_by):
    """Ctrl-C during the colcon build: a colcon that lost the SIGINT (seen once in CI under load: the command
    hung) gets SIGTERM, then SIGKILL, each after its grace (rvd.system.launcher.BUILD_STOP_S)."""
    from rvd.system import launcher

    monkeypatch.setattr(launcher, "BUILD_STOP_S", (0.5, 0.5))
    code = ("import signal, time\n" + "".join(f"signal.signal(signal.{s}, signal.SIG_IGN)\n" for s in ignores)
            + "print('ready', flush=True)\ntime.sleep(60)\n")
    proc = subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        stopper = threading.Thread(target=launcher._stop_build, args=(proc,), daemon=True)
        stopper.start()
        stopper.join(timeout=10)                      # a stop that hangs fails here, never hangs the suite
        assert not stopper.is_alive() and proc.returncode == -ended_by, proc.returncode
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
