"""One home per rule: each test fails if a second copy of its rule comes back (docs/architecture.md).

What is validated and why: a rule written twice drifts (the lockstep window was written three
times, message validity twice, the estimate-target pairing three ways). These tests read the
code: the rule's home must be used by every path, and its tell-tale expressions must appear
nowhere else. They are deliberately literal: a new copy, even a faithful one, fails them.
"""
import ast
import re
from pathlib import Path

import pytest

from rvd.params.nodes import COMMON_PARAMETERS, NODE_PARAMETERS
from rvd.params.rules import Rule
from rvd.recording import runs
from rvd.sim import plant_phases
from rvd.sim.plant_phases import Event, Phase, PlantPhases, TransitionError
from rvd.wire import codec

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "src" / "rvd"
ROS = ROOT / "ros2_ws" / "src" / "rvd_ros" / "rvd_ros"


def sources(*dirs, exclude=()):
    out = {}
    for d in dirs:
        for p in ([Path(d)] if Path(d).is_file() else sorted(Path(d).rglob("*.py"))):
            rel = p.relative_to(ROOT).as_posix()
            if not any(rel.endswith(e) for e in exclude):
                out[rel] = p.read_text()
    return out


def offenders(pattern, files):
    rx = re.compile(pattern)
    return [f"{f}:{i + 1}: {line.strip()}" for f, text in files.items()
            for i, line in enumerate(text.splitlines()) if rx.search(line) and not line.strip().startswith("#")]


def test_the_lockstep_step_rules_live_in_stepping_only():
    """The stamp window and the watchdog's count: rvd.sim.stepping (called by the arbiter and the kernel)."""
    files = sources(LIB, ROS, exclude=("sim/stepping.py",))
    assert not offenders(r"\bk\s*-\s*(self\.|est\.)?(lag|D)\b", files)            # the window k - D <= i
    assert not offenders(r"streak\s*(\+=|>=)|\bi\[0\]\s*(\+=|>=)", files)             # the watchdog's count
    assert not offenders(r"lag\s*>=\s*K|not\s+0\s*<=\s*lag\s*<", files)                # the lag check
    text = (LIB / "sim" / "compiled.py").read_text() + (LIB / "sim" / "arbiter.py").read_text()
    assert text.count("command_verdict(") >= 2 and "watchdog_step" in (LIB / "sim" / "compiled.py").read_text()


def test_the_bag_readers_decode_with_the_nodes_codec():
    assert runs.DECODERS[runs.TRUTH_TOPIC] is codec.decode_relative_state
    assert runs.DECODERS[runs.TARGET_TOPIC] is codec.check_target
    assert runs.DECODERS[runs.STATUS_TOPIC] is codec.decode_diagnostic_values
    # nobody outside the wire reads message fields from message objects (no second decoder)
    files = sources(LIB, ROS, exclude=("wire/fields.py", "wire/codec.py", "wire/cdr.py"))
    assert not offenders(r"\.pose\.pose\.|\.twist\.twist\.|\.wrench\.force", files)
    assert not offenders(r"mcap_ros2\.decoder|DecoderFactory", sources(LIB))


def test_one_estimate_target_pairing():
    files = sources(LIB, ROS, exclude=("sim/pairing.py",))
    assert not offenders(r"_pending\s*[:=]|PENDING_ESTIMATES\s*=|TARGET_BUFFER\s*=", files)
    users = [f for f, t in files.items() if "Pairing()" in t]
    assert sorted(users) == ["src/rvd/cli/replay.py", "src/rvd/sim/controller_session.py"], users


def test_one_table_of_clocks():
    files = sources(LIB, ROS, exclude=("params/nodes.py", "system/launcher.py"))
    assert not offenders(r"^[^`]*use_sim_time['\"]?\s*[:=]+\s*(True|true)|WALL_TIME|sim\s*=\s*node\s+not\s+in", files)
    launch = (ROOT / "ros2_ws" / "src" / "rvd_ros" / "launch" / "rendezvous.launch.py").read_text()
    assert "if spec.sim_time:" in launch            # the launch file asks the run description (the table)


def test_one_parameter_validator():
    for node, table in {"common": COMMON_PARAMETERS, **NODE_PARAMETERS}.items():
        for name, spec in table.items():
            assert isinstance(spec.rule, Rule), (node, name)
    files = sources(LIB / "params", LIB / "campaign" / "spec.py", ROS, exclude=("params/rules.py",))
    assert not offenders(r"def _(positive|non_negative|choice|count|number|string_list|int)\b", files)
    assert not offenders(r"def _check_value|def _coerce", files)


def test_one_yaml_reader_and_writer():
    files = sources(LIB, ROS, ROOT / "scripts", exclude=("base/yamlio.py",))
    assert not offenders(r"\byaml\.(safe_)?(dump|load)|import yaml", files)


def test_one_progress_display_and_one_html_helper():
    files = sources(LIB, ROS)
    assert [f for f, t in files.items() if re.search(r"^\s*from tqdm|^\s*import tqdm", t, re.M)] == \
        ["src/rvd/base/progress.py"]
    assert [f for f, t in files.items() if "<style" in t or "<table" in t] == ["src/rvd/report/html.py"]


def test_the_progress_record_is_parsed_never_a_sentence():
    files = sources(LIB / "system")
    assert not offenders(r"progress:\s|re\.compile", {f: t for f, t in files.items() if "progress" in f})
    assert "from rvd.sim.progress_record import parse" in (LIB / "system" / "run_progress.py").read_text()


# --- the plant's phases -------------------------------------------------------------------------

def test_the_plant_phases_are_a_state_machine():
    m = PlantPhases()
    assert m.phase is Phase.DISCOVERY and m.starting and not m.takes_commands
    for event, phase in ((Event.MATCHED, Phase.HANDSHAKE), (Event.ANSWERED, Phase.RUNNING),
                         (Event.END, Phase.ENDING), (Event.DRAINED, Phase.ENDED)):
        assert m.fire(event) is phase
    assert m.over and [h[1] for h in m.history] == [Event.MATCHED, Event.ANSWERED, Event.END, Event.DRAINED]
    with pytest.raises(TransitionError):
        m.fire(Event.ANSWERED)                       # nothing after the end
    with pytest.raises(TransitionError):
        PlantPhases().fire(Event.ANSWERED)           # no answer before the handshake
    stopped = PlantPhases()
    stopped.fire(Event.END)                          # a run the guard stopped in discovery
    assert stopped.phase is Phase.ENDING and not stopped.can(Event.MATCHED)
    # every phase is reachable and ENDED is reachable from each
    reach = {Phase.DISCOVERY}
    for _ in Phase:
        reach |= {b for (a, _e), b in plant_phases.TRANSITIONS.items() if a in reach}
    assert reach == set(Phase)


def test_the_nodes_keep_no_phase_or_state_strings_of_their_own():
    plant, ctl = (ROS / "plant_sim.py").read_text(), (ROS / "adaptive_controller.py").read_text()
    assert not re.search(r"_phase\s*=|phase\w*\s*==\s*'|'draining'", plant)
    assert not re.search(r"self\._state\s*=|self\._active\s*=", ctl)


def test_the_diagram_in_the_docs_is_the_machine():
    text = (ROOT / "docs" / "plant.md").read_text()
    assert plant_phases.mermaid() in text, "regenerate: python -m rvd.contract (docs/plant.md)"


@pytest.mark.parametrize("module", sorted(p.name for p in ROS.glob("*.py")))
def test_each_node_module_is_at_most_300_lines(module):
    n = len((ROS / module).read_text().splitlines())
    assert n <= 300, f"{module}: {n} lines of wire, timers and status at most 300"


def test_the_node_modules_hold_no_rules_of_the_loop():
    """The nodes are adapters: the command verdicts, the admission and the law are the library's."""
    tree_names = set()
    for p in ROS.glob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("rvd."):
                tree_names |= {f"{node.module}.{a.name}" for a in node.names}
    assert "rvd.sim.arbiter.Verdict" not in tree_names and "rvd.sim.safety.EstimateAdmission" not in tree_names
    assert "rvd.control.backstepping.make_controller" not in tree_names
