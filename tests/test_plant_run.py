"""rvd.sim.plant_run: the plant node's run without ROS (step statuses, divergence, the results file)."""
import math
import os

import numpy as np
import pytest

from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.plant_run import PlantRun, write_results


def _run(**kw):
    return PlantRun(ScenarioConfig().with_overrides(timing={"duration_s": 1.0}), **kw)


def test_the_steps_equal_the_in_process_loop():
    """Driven with run_closed_loop's wrenches, the states are its states bit for bit."""
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 2.0})
    ref = run_closed_loop(cfg)
    pr = PlantRun(cfg)
    for k in range(pr.K):
        assert pr.arbiter.offer(k, k * pr.T_ns, ref.u[k]).value == "apply"
        assert pr.advance(pr.arbiter.wrench(k)) == ""
    r = pr.results()
    assert r["complete"] and np.array_equal(r["x"], ref.x) and np.array_equal(r["u"], ref.u)


def test_one_step_status_per_stamp_and_every_refusal_named():
    pr = _run()
    pr.advance(np.zeros(6))                                  # step 1 reached
    T = pr.T_ns
    assert pr.take_status(0, {"h": "0.25", "compute_time_s": "1e-5"}) is None
    assert pr.take_status(0, {"h": "0.25"}) is None           # the same again: a repeat, not counted
    assert pr.take_status(0, {"h": "0.5"}) == "conflict"
    assert pr.take_status(T // 2, {"h": "0.5"}) == "off_grid"
    assert pr.take_status(5 * T, {"h": "0.5"}) == "future"
    assert pr.take_status(T, {"h": "oops"}) == "bad_value"
    assert pr.take_status(T, {"h": "1.5"}) == "out_of_range"
    assert pr.take_status(T, {"h": "nan"}) is None            # nominal: no switching function
    assert pr.h[0] == 0.25 and pr.compute_s[0] == 1e-5 and math.isnan(pr.h[1])
    assert dict(pr.status_refusals.counts) == {"conflict": 1, "off_grid": 1, "future": 1, "bad_value": 1,
                                               "out_of_range": 1}
    assert pr.statuses_received == 2 and pr.statuses_complete()


def test_divergence_is_named_and_ends_with_the_state():
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 1.0}, divergence={"max_velocity_mps": 1e-6})
    pr = PlantRun(cfg)
    why = pr.advance(np.array([1e3, 0, 0, 0, 0, 0]))
    r = pr.results()
    assert why and r["diverged"] == why and r["diverged_at_s"] == pytest.approx(0.1) and r["steps"] == 1


def test_a_lag_as_long_as_the_run_is_refused():
    with pytest.raises(ConfigError, match="command_lag_s"):
        _run(command_lag_s=1.0)


def test_results_go_to_the_fallback_when_the_target_refuses(tmp_path):
    blocked = tmp_path / "ro"
    blocked.mkdir()
    (blocked / "sub").write_text("a file where a directory is needed")
    data = _run().results()
    path, errors = write_results(data, blocked / "sub" / "r.npz", tmp_path / "fallback")
    assert path == tmp_path / "fallback" / f"plant_results_{os.getpid()}.npz" and len(errors) == 1
    with np.load(path) as d:
        assert int(d["steps_planned"]) == 10
    assert not list((tmp_path / "fallback").glob("*.part"))   # no temporary file left


def test_the_plant_status_counts_a_second_source_as_an_intrusion():
    """Two different wrenches for one stamp end the run as an intrusion (D71) before the graph guard has
    seen anyone: /rvd/plant/status must say so (``intrusions``, ``intruders``), not the guard's zero."""
    from rvd.params.nodes import PLANT_PARAMETERS
    from rvd.sim.plant_session import PlantSession
    from rvd.wire.codec import WrenchEncoder

    class Quiet:
        def info(self, text):
            pass
        warning = error = info

    p = {n: spec.default for n, spec in PLANT_PARAMETERS.items()}
    s = PlantSession(ScenarioConfig(), p, Quiet())
    s.startup_tick([])                                           # endpoints matched: the handshake
    enc = WrenchEncoder()
    assert s.take_wrench(enc.encode(0, np.zeros(6)), 1) == (True, True)
    s.take_wrench(enc.encode(0, np.ones(6)), 2)                 # another wrench for the same stamp
    level, text, values = s.status([], {"intrusions": 0, "intruders": ""}, {})
    assert s.phases.over and s.end_reason == "intrusion"
    assert values["intrusions"] == 1 and values["intruders"] == "unknown (two sources) on /rvd/wrench_cmd"
    assert level == 2 and text.startswith("intruded: unknown (two sources)")
