"""rvd-report, rvd-replay and rvd.recording.runs on real bags.

The bags are recorded from in-process closed-loop runs (rvd.sim.closed_loop.run_closed_loop) of the
paper scenario: every sample becomes real ROS 2 messages (nav_msgs/Odometry, WrenchStamped,
Clock, DiagnosticArray) serialized by rclpy (no DDS) and written with BagWriter, with the
scenario metadata record, as the recorder node writes them. The controller sees a slightly
noisy estimate, so truth and estimate differ and the replay must use the estimate.
"""
from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock

from rvd.base import exitcodes
from rvd.cli.replay import main as replay_main
from rvd.cli.report import main as report_main
from rvd.control.backstepping import DIAG_FIELDS, make_controller
from rvd.dynamics.attitude import mrp_to_short
from rvd.dynamics.orbit import KeplerOrbit, TargetState, lvlh_rates_from_eci
from rvd.params.scenario import load_scenario
from rvd.recording import BagWriter, check_bag
from ros_harness import odometry_to_state, odometry_to_target

from rvd.recording.runs import load_run
from rvd.wire.fields import relative_state_fields
from rvd.wire.names import seconds_to_ns
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.metrics import METRIC_KEYS, compute_metrics, format_table, format_value, network_coverage
from rvd.wire.names import CLOCK_TOPIC as TOPIC_CLOCK
from rvd.wire.names import ESTIMATE_TOPIC as TOPIC_ESTIMATE
from rvd.wire.names import STATUS_TOPIC as TOPIC_STATUS
from rvd.wire.names import TARGET_TOPIC as TOPIC_TARGET
from rvd.wire.names import TRUTH_TOPIC as TOPIC_TRUTH
from rvd.wire.names import WRENCH_TOPIC as TOPIC_WRENCH

NOISE = np.array([1e-3] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-5] * 3)  # estimate noise (1 sigma)
LATENCY_NS = 2_000_000  # [ns] wrench and status received 2 ms after the estimate
TYPES = {
    TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
    TOPIC_TARGET: "nav_msgs/msg/Odometry",
    TOPIC_TRUTH: "nav_msgs/msg/Odometry",
    TOPIC_ESTIMATE: "nav_msgs/msg/Odometry",
    TOPIC_WRENCH: "geometry_msgs/msg/WrenchStamped",
    TOPIC_STATUS: "diagnostic_msgs/msg/DiagnosticArray",
}
FIGS_ONE = {"fig2_translation.png", "fig3_rotation.png", "fig4_approximation_error.png"}   # no one-line comparisons


class NoisyEstimate:
    """A controller seeing the state through a noisy estimator; keeps what it saw."""

    def __init__(self, inner, seed: int):
        self.inner = inner
        self.variant = inner.variant
        self.rng = np.random.default_rng(seed)
        self.seen: list[tuple[float, np.ndarray]] = []

    @property
    def diag(self):
        return self.inner.diag

    def reset(self):
        self.inner.reset()
        self.seen.clear()

    def compute(self, t, x, target):
        xe = x + NOISE * self.rng.standard_normal(12)
        self.seen.append((t, xe))
        return self.inner.compute(t, xe, target)


# --------------------------------------------------------------------------- messages

def _stamp(msg, t_ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)


def relative_odom(t_ns: int, x) -> Odometry:
    msg = Odometry()
    _stamp(msg, t_ns)
    msg.header.frame_id, msg.child_frame_id = "target_lvlh", "pursuer_body"
    position, orientation, linear, angular = relative_state_fields(x)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = map(float, position)
    q.x, q.y, q.z, q.w = map(float, orientation)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = map(float, linear)
    ang.x, ang.y, ang.z = map(float, angular)
    return msg


def target_odom(t_ns: int, r_eci, v_eci) -> Odometry:
    msg = Odometry()
    _stamp(msg, t_ns)
    msg.header.frame_id, msg.child_frame_id = "eci", "target_lvlh"
    p = msg.pose.pose.position
    p.x, p.y, p.z = map(float, r_eci)
    _, r_dot, nu_dot = lvlh_rates_from_eci(r_eci, v_eci)
    msg.twist.twist.linear.x = r_dot
    msg.twist.twist.angular.z = nu_dot
    return msg


def wrench(t_ns: int, u) -> WrenchStamped:
    msg = WrenchStamped()
    _stamp(msg, t_ns)
    msg.header.frame_id = "pursuer_body"
    f, tq = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, tq.x, tq.y, tq.z = map(float, u)
    return msg


def status(t_ns: int, diag, variant: str) -> DiagnosticArray:
    msg = DiagnosticArray()
    _stamp(msg, t_ns)
    values = [KeyValue(key=k, value=repr(float(v))) for k, v in zip(DIAG_FIELDS, diag)]
    values.append(KeyValue(key="variant", value=variant))
    msg.status = [DiagnosticStatus(name="rvd_controller", hardware_id="rvd", message="ok",
                                   values=values)]
    return msg


def clock(t_ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
    return msg


def record(cfg, bag_dir: Path, seed: int, *, with_status: bool = True, close: bool = True,
           estimate_late_ns=None):
    """Run the closed loop of ``cfg`` and write it as the recorder would; (run, seen, writer).
    ``estimate_late_ns(k)``: how much later than its stamp the recorder took estimate k."""
    ctrl = NoisyEstimate(make_controller(cfg), seed)
    run = run_closed_loop(cfg, controller=ctrl)
    orbit = KeplerOrbit.from_config(cfg.orbit)
    writer = BagWriter(bag_dir, max_chunk_interval_s=None, background_flush=False, metadata={
        "scenario": {"yaml": cfg.to_yaml()},
        "software": {"version": "0.1.0", "git_commit": "0123456789abcdef"},
        "command_line": {"argv": "ros2 launch rvd_ros rendezvous.launch.py"},
    })
    for topic, type_name in TYPES.items():
        if with_status or topic != TOPIC_STATUS:
            writer.add_topic(topic, type_name)

    def put(topic, msg, log_ns):
        writer.write(topic, serialize_message(msg), log_ns)

    K = len(run.u)
    for k in range(K + 1):
        t_ns = seconds_to_ns(run.t[k])
        put(TOPIC_CLOCK, clock(t_ns), t_ns)
        put(TOPIC_TRUTH, relative_odom(t_ns, run.x[k]), t_ns)
        if k == K:
            break
        r_eci, v_eci = orbit.eci_state(run.t[k])
        put(TOPIC_TARGET, target_odom(t_ns, r_eci, v_eci), t_ns)
        put(TOPIC_ESTIMATE, relative_odom(t_ns, ctrl.seen[k][1]),
            t_ns + (estimate_late_ns(k) if estimate_late_ns else 0))
        put(TOPIC_WRENCH, wrench(t_ns, run.u[k]), t_ns + LATENCY_NS)
        if with_status:
            put(TOPIC_STATUS, status(t_ns, run.diag[k], cfg.controller.variant), t_ns + LATENCY_NS)
    if close:
        writer.close()
    else:
        writer.flush()
    return run, np.array([x for _, x in ctrl.seen]), writer


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for gains, duration in (("29", 60.0), ("30", 40.0)):
        cfg = load_scenario(None, controller={"gains": gains}, timing={"duration_s": duration})
        path = root / f"gains_{gains}"
        run, seen, _ = record(cfg, path, seed=int(gains))
        out[gains] = (path, cfg, run, seen)
    return out


def _same_metrics(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for k, v in want.items():
        if v is None or got[k] is None:
            assert got[k] == v, k
        elif isinstance(v, dict):
            assert got[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
        else:
            assert got[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


# --------------------------------------------------------------------------- helpers

def test_odometry_helpers_round_trip():
    rng = np.random.default_rng(7)
    cfg = load_scenario(None)
    orbit = KeplerOrbit.from_config(cfg.orbit)
    for _ in range(20):
        x = rng.normal(size=12) * [20, 20, 20, 0.4, 0.4, 0.4, 1, 1, 1, 0.1, 0.1, 0.1]
        x[3:6] = mrp_to_short(x[3:6])  # the wire carries the short set
        back = odometry_to_state(relative_odom(0, x))
        assert np.allclose(back, x, rtol=0, atol=1e-13)
        t = rng.uniform(0, 6000)
        r, v = orbit.eci_state(t)
        got = odometry_to_target(target_odom(0, r, v), orbit.mu)
        want = TargetState.from_eci(r, v, orbit.mu)
        assert np.allclose(got.as_array(), want.as_array(), rtol=1e-14, atol=0)


# --------------------------------------------------------------------------- load_run

def test_load_run_gives_back_the_run(bags):
    path, cfg, run, _ = bags["29"]
    got, got_cfg, info = load_run(path)
    assert got_cfg.to_dict() == cfg.to_dict()
    assert got.label == "gains_29"
    assert np.allclose(got.t, run.t, rtol=0, atol=1e-12)
    assert np.allclose(got.x, run.x, rtol=0, atol=1e-12)
    assert np.array_equal(got.u, run.u)
    assert np.array_equal(got.h, run.h)
    assert np.array_equal(got.diag, run.diag)
    assert info["steps"] == len(run.u) and info["wrench_matched"] == len(run.u)
    assert info["wrench_held"] == 0 and info["status_matched"] == len(run.u)
    assert info["metadata"]["software"]["git_commit"] == "0123456789abcdef"
    assert info["variant"] == "full"


def test_load_run_from_the_estimate(bags):
    path, _, run, seen = bags["29"]
    got, _, info = load_run(path, state="estimate", label="est")
    assert info["state_topic"] == TOPIC_ESTIMATE and got.label == "est"
    assert len(got.t) == len(run.u)  # the controller saw K estimates
    assert np.allclose(got.x, seen, rtol=0, atol=1e-12)
    assert not np.allclose(got.x, run.x[:-1], rtol=0, atol=1e-6)
    assert np.array_equal(got.u, run.u[:-1])


def test_load_run_of_an_unfinished_bag_without_status(tmp_path):
    cfg = load_scenario(None, controller={"variant": "nominal"}, timing={"duration_s": 5.0})
    run, _, writer = record(cfg, tmp_path / "killed", seed=1, with_status=False, close=False)
    try:
        assert not (tmp_path / "killed" / "metadata.yaml").exists()
        got, _, info = load_run(tmp_path / "killed")
        assert np.allclose(got.x, run.x, rtol=0, atol=1e-12)
        assert np.array_equal(got.u, run.u)
        assert np.all(np.isnan(got.h)) and got.diag is None
        assert info["status_matched"] == 0 and not info["has_diagnostics"]
    finally:
        writer.close()


# --------------------------------------------------------------------------- rvd-report

def test_report_one_bag(bags, tmp_path, capsys):
    path, cfg, run, _ = bags["29"]
    out = tmp_path / "report"
    assert report_main([str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    # the adaptive law's run: with the coverage of its network, from the bag's scenario (as the launcher's)
    _same_metrics(metrics, compute_metrics(run.t, run.x, run.u, run.h, coverage=network_coverage(cfg, run.t, run.x)))
    assert metrics["coverage_min"] is not None
    table = format_table({"gains_29": metrics})
    assert table in printed
    assert printed.splitlines()[0].split() == ["metric", "gains_29"]
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs == FIGS_ONE
    page = (out / "report.html").read_text()
    assert "<pre class=\"metrics-table\">" not in page and html.escape(table) not in page    # the metrics once
    for k in METRIC_KEYS:
        assert f"<td>{html.escape(format_value(metrics[k]))}</td>" in page, k
    assert "Fig. 2 (gains_29): relative position r [m]" in page and "Fig. 4 (gains_29)" in page
    images = page.split('src="data:image/png;base64,')[1:]
    assert len(images) == len(FIGS_ONE)
    assert base64.b64decode(images[0].split('"', 1)[0])[:8] == b"\x89PNG\r\n\x1a\n"
    for text in ("gains_29", str(path), "controller variant", "0123456789abcdef",
                 "eccentricity", "ros__parameters"):
        assert text in page


def test_report_overlays_two_bags(bags, tmp_path, capsys):
    (p29, c29, r29, _), (p30, c30, r30, _) = bags["29"][0:4], bags["30"][0:4]
    out = tmp_path / "both"
    assert report_main([str(p29), str(p30), "--out", str(out),
                        "--labels", "gains (29)", "gains (30)"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "gains (29)" in header and "gains (30)" in header
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["gains (29)", "gains (30)"]
    for label, c, r in (("gains (29)", c29, r29), ("gains (30)", c30, r30)):
        _same_metrics(metrics[label], compute_metrics(r.t, r.x, r.u, r.h, coverage=network_coverage(c, r.t, r.x)))
    assert max(metrics["gains (30)"]["peak_force_N"]) > max(metrics["gains (29)"]["peak_force_N"])
    pngs = {p.name for p in out.glob("*.png")}
    per_run = {n.replace(".png", f"_{i}.png") for n in FIGS_ONE if n[:4] in ("fig2", "fig3", "fig4")
               for i in (0, 1)}
    compare = {"fig7_compare_r.png", "fig8_compare_sigma.png", "fig9_compare_v.png", "fig10_compare_omega.png"}
    assert pngs == per_run | compare
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(pngs)
    assert "Fig. 2 (gains (30))" in page and "Fig. 7: relative position r of every run overlaid" in page
    assert "0: gains (29), 1: gains (30)" in page               # what the _0 / _1 suffixes mean


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
MEASURE = """<script>window.addEventListener('load', () => {
  const d = document.documentElement;
  const widest = Math.max(...[...document.querySelectorAll('body *')].map(e => e.getBoundingClientRect().right));
  document.title = JSON.stringify({scroll: d.scrollWidth, inner: window.innerWidth, widest: Math.ceil(widest)});
});</script>"""


@pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium here (Debian package chromium; .ci/run installs it)")
@pytest.mark.parametrize("width", [1280, 800])
def test_report_page_fits_the_window_in_headless_chromium(bags, tmp_path, width):
    """The two-bag report, long paths and command lines included, rendered by Chromium: no horizontal overflow."""
    (p29, *_), (p30, *_) = bags["29"], bags["30"]
    out = tmp_path / "both"
    assert report_main([str(p29), str(p30), "--out", str(out)]) == 0
    page = (out / "report.html").read_text()
    long_cell = "x" * 400 + "/" + "y" * 300                   # a path no word break can split
    page = page.replace("</body>", f"<table class='bags'><tr><td>{long_cell}</td></tr></table></body>")
    probe = out / "probe.html"
    probe.write_text(page.replace("</head>", MEASURE + "</head>", 1))
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'chr'}",
           f"--window-size={width},900", "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    m = re.search(r"<title>(\{.*?\})</title>", dom.stdout)
    assert m, dom.stderr[-2000:]
    size = json.loads(html.unescape(m.group(1)))
    assert size["scroll"] <= size["inner"] and size["widest"] <= size["inner"], size


def test_report_rejects_bad_labels_and_missing_bags(bags, tmp_path, capsys):
    path = str(bags["29"][0])
    with pytest.raises(SystemExit) as exc:
        report_main([path, "--out", str(tmp_path), "--labels", "a", "b"])
    assert exc.value.code == 2
    assert report_main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 1
    assert "no bag at" in capsys.readouterr().err


# --------------------------------------------------------------------------- rvd-replay

def test_replay_reproduces_the_recorded_wrench(bags, tmp_path, capsys):
    path, _, run, _ = bags["29"]
    out = tmp_path / "replay.json"
    assert replay_main([str(path), "--rerun-controller", "--json", str(out),
                        "--tolerance", "1e-9"]) == 0
    printed = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["steps"] == len(run.u) and res["controller"] == "full" and res["pass"]
    assert set(res["max_abs_diff"]) == {"fx", "fy", "fz", "tx", "ty", "tz"}
    assert res["max"] < 1e-9
    for axis in ("fx", "fy", "fz", "tx", "ty", "tz"):
        assert any(line.split()[:1] == [axis] for line in printed.splitlines())
    assert f"steps compared: {len(run.u)}" in printed


def test_replay_judges_freshness_by_the_live_controller_for_the_stamps_it_answered(tmp_path, capsys):
    # a loaded recorder stalled from t = 10 s and took estimates 100-110 together at t = 11.1 s, six
    # of them older than the guard's 0.5 s by then: the controller had answered them (their wrenches
    # are in the bag), so they were fresh by its clock, and the re-run admits them as it did (the
    # recorder's clock had turned them into "stale" refusals and the re-run's law state away from
    # the live one: a FAIL, seen in a loaded test run)
    cfg = load_scenario(None, timing={"duration_s": 20.0})
    path = tmp_path / "late"
    drained_ns = 11_100_000_000
    run, _, _ = record(cfg, path, seed=3, estimate_late_ns=lambda k: (
        drained_ns - k * 100_000_000 if 100 <= k <= 110 else 0))
    out = tmp_path / "replay.json"
    assert replay_main([str(path), "--rerun-controller", "--json", str(out), "--tolerance", "1e-9"]) == 0
    res = json.loads(out.read_text())
    assert res["steps"] == len(run.u) and res["estimates_refused"] == {} and res["max"] < 1e-9, res


def test_replay_with_another_controller_differs(bags, tmp_path, capsys):
    path = bags["29"][0]
    out = tmp_path / "nominal.json"
    assert replay_main([str(path), "--rerun-controller", "--controller", "nominal",
                        "--json", str(out), "--tolerance", "1e-9"]) == 1
    res = json.loads(out.read_text())
    assert res["controller"] == "nominal" and not res["pass"]
    assert res["max"] > 1e-2
    assert "FAIL" in capsys.readouterr().out
    # the default bound (1e-9) is a bound too: another law never passes (D80)
    assert replay_main([str(path), "--rerun-controller", "--controller", "nominal"]) == 1


def _results_beside(bag: Path, tmp_path: Path, by, names) -> Path:
    """A copy of the bag with a plant results file that credits step k to ``names[by[k]]``."""
    copy = tmp_path / "run"
    shutil.copytree(bag, copy)
    shares = [{"node": n, "steps": int(np.sum(np.asarray(by) == j))} for j, n in enumerate(names)]
    np.savez(copy / "plant_results.npz", commanded_by=np.asarray(by, dtype=np.int16),
             controllers_json=json.dumps(shares), disputed_from_step=-1)
    return copy


def test_replay_compares_only_the_steps_the_law_flew(bags, tmp_path, capsys):
    """Who flew each step (the plant's results beside the bag) decides what is compared: another
    node's steps are named and not compared; none of the law's: CANNOT TELL (exit 7), never pass."""
    path, _, run, _ = bags["29"]
    K = len(run.u)
    # the plant says another node flew every step: nothing of the law's to compare
    other = _results_beside(path, tmp_path / "a", [0] * K, ["/pd_controller"])
    out = tmp_path / "other.json"
    assert replay_main([str(other), "--rerun-controller", "--json", str(out)]) == exitcodes.CANNOT_TELL
    res = json.loads(out.read_text())
    assert res["verdict"] == "cannot tell" and not res["pass"] and res["steps"] == 0
    assert res["flown_by_others"] == {"/pd_controller": K} and res["provenance"] == "results"
    assert "CANNOT TELL" in capsys.readouterr().out
    # the first half flown by the law's node, the rest by another: only the first half is compared, and passes
    half = _results_beside(path, tmp_path / "b", [0] * (K // 2) + [1] * (K - K // 2), ["/rvd_controller", "/pd"])
    assert replay_main([str(half), "--rerun-controller", "--json", str(out)]) == exitcodes.OK
    res = json.loads(out.read_text())
    assert res["steps"] == K // 2 and res["flown_by_others"] == {"/pd": K - K // 2} and res["verdict"] == "pass"
    # the same, re-run as another law: the compared steps differ: FAIL, whatever else is unknown
    assert replay_main([str(half), "--rerun-controller", "--controller", "nominal"]) == exitcodes.FAILURE
    # a step whose commander is unknown (-1): the law's steps pass, but the run cannot be vouched for
    unknown = _results_beside(path, tmp_path / "c", [0] * (K - 1) + [-1], ["/rvd_controller"])
    assert replay_main([str(unknown), "--rerun-controller", "--json", str(out)]) == exitcodes.CANNOT_TELL
    assert json.loads(out.read_text())["flown_by_others"] == {"unknown": 1}
    # --node names the law's node; a name that flew nothing: nothing compared
    assert replay_main([str(path), "--rerun-controller", "--node", "someone_else"]) == exitcodes.CANNOT_TELL
    assert replay_main([str(path), "--rerun-controller", "--node", "rvd_controller"]) == exitcodes.OK


def test_replay_of_a_bag_without_step_statuses_cannot_tell(tmp_path, capsys):
    cfg = load_scenario(None, timing={"duration_s": 5.0})
    record(cfg, tmp_path / "bag", seed=3, with_status=False)
    assert replay_main([str(tmp_path / "bag"), "--rerun-controller"]) == exitcodes.CANNOT_TELL
    assert "CANNOT TELL" in capsys.readouterr().out


def test_replay_with_a_config_file(bags, tmp_path):
    path, cfg, _, _ = bags["30"]
    cfg_file = tmp_path / "scenario.yaml"
    cfg_file.write_text(cfg.to_yaml())
    out = tmp_path / "r.json"
    assert replay_main([str(path), "--rerun-controller", "--config", str(cfg_file),
                        "--json", str(out), "--tolerance", "1e-9"]) == 0
    # the gains (29) scenario is not the one that ran
    cfg_file.write_text(cfg.with_overrides(controller={"gains": "29"}).to_yaml())
    assert replay_main([str(path), "--rerun-controller", "--config", str(cfg_file),
                        "--tolerance", "1e-9"]) == 1


def _isolated_env(tmp_path: Path, prefix: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("RVD_BAG_PLAYER", None)
    env["AMENT_PREFIX_PATH"] = str(prefix) if prefix else str(tmp_path / "no-prefix")
    env["RVD_ROS2_WS"] = str(tmp_path / "no-ws")
    return env


def test_replay_without_a_built_workspace_says_so(bags, tmp_path, monkeypatch, capsys):
    for k, v in _isolated_env(tmp_path).items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("RVD_BAG_PLAYER", raising=False)
    assert replay_main([str(bags["29"][0]), "--rate", "2"]) == 1
    err = capsys.readouterr().err
    assert "bag_player" in err and "colcon build" in err and "--rerun-controller" in err


def test_replay_execs_the_bag_player(bags, tmp_path):
    prefix = tmp_path / "prefix"
    player = prefix / "lib" / "rvd_ros" / "bag_player"
    player.parent.mkdir(parents=True)
    player.write_text(f"#!{sys.executable}\nimport json, sys\nprint(json.dumps(sys.argv[1:]))\n")
    player.chmod(0o755)
    bag = str(bags["29"][0])
    proc = subprocess.run(
        [sys.executable, "-m", "rvd.cli.replay", bag, "--rate", "2", "--start-offset", "1.5",
         "--topics", "/rvd/relative/estimate", "/rvd/target/odom", "--loop"],
        env=_isolated_env(tmp_path, prefix), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == [bag, "--rate", "2.0", "--start-offset", "1.5", "--topics",
                                       "/rvd/relative/estimate", "/rvd/target/odom", "--loop"]


def test_library_and_clis_do_not_import_ros():
    code = ("import sys, rvd.recording.runs, rvd.cli.report, rvd.cli.replay; "
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'nav_msgs', 'geometry_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'rosbags')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --------------------------------------------------------------------------- hostile data

POISON_STEP = 7  # the poisoned stamps are those of this step (a real message exists at each)


def poison(writer, run, seed: int = 11) -> dict[str, dict[str, int]]:
    """Write poison messages beside the real ones of step POISON_STEP (received after them, so
    that accepting one would replace the real message of that stamp); return what each is."""
    rng = np.random.default_rng(seed)
    t_ns = seconds_to_ns(run.t[POISON_STEP])
    late = t_ns + 2 * LATENCY_NS
    full = serialize_message(wrench(t_ns, run.u[POISON_STEP] + 1.0))
    writer.write(TOPIC_WRENCH, full[:len(full) // 2], late)                     # truncated CDR
    writer.write(TOPIC_ESTIMATE, b"\x00\x01\x00\x00" + rng.bytes(300), late)   # random bytes
    writer.write(TOPIC_TARGET, b"\x00\x01\x00\x00" + rng.bytes(8), late)       # 12 bytes, needs more
    bad = status(t_ns, run.diag[POISON_STEP] + 1.0, "full")
    bad.status[0].values[0].value = "oops"                                     # h: 'oops'
    writer.write(TOPIC_STATUS, serialize_message(bad), late)
    odd = relative_odom(t_ns, run.x[POISON_STEP])
    odd.pose.pose.orientation.w = odd.pose.pose.orientation.x = 0.0
    odd.pose.pose.orientation.y = odd.pose.pose.orientation.z = 0.0              # not a rotation
    writer.write(TOPIC_TRUTH, serialize_message(odd), late)
    writer.write(TOPIC_WRENCH, b"\x00\x01", late + 1)                          # 2 bytes
    # the reasons of the nodes' own decoders (rvd.wire.codec), for the same bytes
    return {TOPIC_WRENCH: {"malformed": 2}, TOPIC_ESTIMATE: {"malformed": 1},
            TOPIC_TARGET: {"malformed": 1}, TOPIC_STATUS: {"bad_value": 1},
            TOPIC_TRUTH: {"not_a_rotation": 1}}


@pytest.fixture(scope="module")
def poisoned(tmp_path_factory):
    """A 10 s run recorded twice: clean, and with poison on every loop input."""
    root = tmp_path_factory.mktemp("poison")
    cfg = load_scenario(None, controller={"gains": "29"}, timing={"duration_s": 10.0})
    record(cfg, root / "clean", seed=3)
    run, _, writer = record(cfg, root / "poisoned", seed=3, close=False)
    expected = poison(writer, run)
    writer.close()
    return root / "clean", root / "poisoned", expected


def test_load_run_skips_and_counts_poison(poisoned):
    """Truncated CDR, random bytes, a 12-byte target, a status with h 'oops' and a truth that
    is no rotation are skipped and counted per topic and reason; the run equals the clean one."""
    clean, bag, expected = poisoned
    want, _, _ = load_run(clean)
    got, _, info = load_run(bag)
    for name in ("t", "x", "u", "h", "diag"):
        assert np.array_equal(getattr(got, name), getattr(want, name), equal_nan=True), name
    assert got.diag_fields == tuple(DIAG_FIELDS)
    state_topics = {TOPIC_TRUTH, TOPIC_WRENCH, TOPIC_STATUS}
    assert info["skipped"] == {t: v for t, v in expected.items() if t in state_topics}
    assert info["skipped_total"] == sum(sum(expected[t].values()) for t in state_topics)
    assert info["problems"] == []
    _, _, info = load_run(bag, state="estimate")
    assert info["skipped"][TOPIC_ESTIMATE] == {"malformed": 1}


def test_report_and_replay_skip_and_count_poison(poisoned, tmp_path, capsys):
    clean, bag, expected = poisoned
    assert report_main([str(clean), "--out", str(tmp_path / "clean")]) == 0
    capsys.readouterr()
    assert report_main([str(bag), "--out", str(tmp_path / "poisoned")]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for topic in (TOPIC_TRUTH, TOPIC_WRENCH, TOPIC_STATUS):
        reason = next(iter(expected[topic]))
        assert any(topic in line and reason in line for line in err.splitlines()), (topic, err)
    metrics = json.loads((tmp_path / "poisoned" / "metrics.json").read_text())
    _same_metrics(metrics, json.loads((tmp_path / "clean" / "metrics.json").read_text()))
    assert "bad_value" in (tmp_path / "poisoned" / "report.html").read_text()
    out = tmp_path / "replay.json"
    assert replay_main([str(bag), "--rerun-controller", "--json", str(out), "--tolerance", "1e-9"]) == 0
    err = capsys.readouterr().err
    res = json.loads(out.read_text())
    assert res["steps"] == 100 and res["pass"]
    assert res["skipped"] == {t: expected[t] for t in (TOPIC_ESTIMATE, TOPIC_TARGET, TOPIC_WRENCH)}
    assert all(t in err for t in (TOPIC_ESTIMATE, TOPIC_TARGET, TOPIC_WRENCH)) and "Traceback" not in err


def _middle_chunk(mcap: Path) -> tuple[int, int]:
    from mcap.reader import make_reader
    with open(mcap, "rb") as handle:
        indexes = sorted(make_reader(handle).get_summary().chunk_indexes, key=lambda i: i.chunk_start_offset)
    index = indexes[len(indexes) // 2]
    return index.chunk_start_offset, index.chunk_length


def _damaged(bags, tmp_path: Path, how: str) -> Path:
    src = bags["29"][0]
    bag = tmp_path / f"{how}_bag"
    shutil.copytree(src, bag)
    mcap = bag / f"{src.name}_0.mcap"
    data = bytearray(mcap.read_bytes())
    offset, length = _middle_chunk(mcap)
    if how == "flipped":
        data[offset + length - 100] ^= 0xFF
    else:  # truncated in the middle chunk, beside the old metadata.yaml
        data = data[:offset + length // 2]
    mcap.write_bytes(bytes(data))
    return bag


@pytest.mark.parametrize("how", ["flipped", "truncated"])
def test_report_and_replay_stop_on_a_damaged_bag(bags, tmp_path, capsys, how):
    """A flipped chunk byte, or a .mcap cut short beside its old metadata.yaml: rvd-report and
    rvd-replay stop with one line (exit 1); with --allow-damaged they go on, warn, and count
    the messages of the lost chunks per topic."""
    bag = _damaged(bags, tmp_path, how)
    out = tmp_path / "report"
    assert report_main([str(bag), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "damaged bag" in err and "--allow-damaged" in err
    assert not out.exists()
    assert replay_main([str(bag), "--rerun-controller"]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "damaged bag" in err
    assert report_main([str(bag), "--out", str(out), "--allow-damaged"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "Traceback" not in err
    if how == "flipped":
        assert "chunk_" in err and TOPIC_TRUTH in err
    else:  # the old metadata.yaml counts more messages than the cut .mcap holds
        assert {"truncated", "metadata_count"} <= set(check_bag(bag).codes())
    assert (out / "metrics.json").exists()
    res_path = tmp_path / "replay.json"
    # a lost chunk in the middle: the law's state after it is not the live one's (cannot tell, never pass); a bag
    # cut short lost only its end
    want = exitcodes.CANNOT_TELL if how == "flipped" else exitcodes.OK
    assert replay_main([str(bag), "--rerun-controller", "--allow-damaged", "--json", str(res_path)]) == want
    res = json.loads(res_path.read_text())
    assert 0 < res["steps"] < 600
    if how == "flipped":
        assert sum(n for v in res["skipped"].values() for n in v.values()) > 0


def test_readers_never_crash_on_flipped_loop_bags(bags, tmp_path, capsys):
    """Random bytes of a loop bag flipped (seeded): load_run either reads or names why not
    (ValueError), rvd-report --allow-damaged and rvd-replay --allow-damaged exit 0 or 1 with
    no traceback (rvd-replay: or 7, cannot tell)."""
    src = bags["30"][0]
    data = (src / f"{src.name}_0.mcap").read_bytes()
    rng = np.random.default_rng(5)
    for i, off in enumerate(rng.integers(0, len(data), 8)):
        bag = tmp_path / f"flip{i}"
        shutil.copytree(src, bag)
        flipped = bytearray(data)
        flipped[int(off)] ^= 0xFF
        (bag / f"{src.name}_0.mcap").write_bytes(bytes(flipped))
        try:
            load_run(bag)
        except ValueError as exc:
            assert str(exc)
        if i < 2:  # the report draws figures (slow): its reading is load_run's
            assert report_main([str(bag), "--out", str(tmp_path / f"r{i}"), "--allow-damaged"]) in (0, 1)
        assert replay_main([str(bag), "--rerun-controller", "--allow-damaged"]) in (0, 1, exitcodes.CANNOT_TELL)
        assert "Traceback" not in capsys.readouterr().err


def test_runs_does_not_import_the_controller():
    code = ("import sys, rvd.recording.runs; "
            "bad = [m for m in ('rvd.control.backstepping', 'rvd.sim.closed_loop') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_replay_refuses_a_hostile_results_file_with_one_line(bags, tmp_path, capsys):
    path = bags["30"][0]
    copy = tmp_path / "run"
    shutil.copytree(path, copy)
    (copy / "plant_results.npz").write_bytes(b"PK\x03\x04 not a zip at all")
    assert replay_main([str(copy), "--rerun-controller"]) == exitcodes.FAILURE
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    np.savez(copy / "plant_results.npz", commanded_by=np.zeros(3, dtype=np.int16), controllers_json="{oops")
    assert replay_main([str(copy), "--rerun-controller"]) == exitcodes.FAILURE
    assert "cannot be read" in capsys.readouterr().err
    # --no-results: who flew each step from the bag's step statuses alone
    assert replay_main([str(copy), "--rerun-controller", "--no-results"]) == exitcodes.OK
