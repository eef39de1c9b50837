"""The interface contract is generated from the code and holds for what a real run writes.

What is validated and why: docs that drift from the code mislead integrators (a results table
listed keys no run wrote, run.json was promised fields it lacked). The key tables, parameter
tables, exit codes, metrics and the plant's state machine are written into the docs from the
code's own tables (``python -m rvd.cli.contract``); this suite fails when a doc differs, when a
real run over DDS writes a status, results or run.json key the tables do not list, and when a
metric differs from its written definition. docs/interfaces.md stays the integrator's contract:
the rules for a third-party controller first, at most 25 kB.
"""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from rvd.cli import contract
from rvd.params.scenario import ScenarioConfig
from rvd.recording.run_info import RECORDER_STATUS_KEYS
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.controller_session import COUNTERS_STATUS_KEYS, STEP_STATUS_KEYS
from rvd.sim.estimator import ESTIMATOR_STATUS_KEYS
from rvd.sim.metrics import FINAL_WINDOW_S, METRIC_DEFINITIONS, METRIC_KEYS, compute_metrics
from rvd.sim.plant_session import PLANT_STATUS_KEYS, RESULTS_KEYS
from rvd.system.launcher import RUN_JSON_KEYS

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_the_docs_are_what_the_code_generates():
    assert contract.main(["--check"]) == 0, "python -m rvd.cli.contract --write"
    assert contract.blocks_used() == set(contract.BLOCKS)


def test_the_interface_page_is_the_integrators_contract():
    text = (DOCS / "interfaces.md").read_text()
    assert len(text.encode()) <= 25_000, f"docs/interfaces.md: {len(text.encode())} bytes, at most 25 kB"
    headings = re.findall(r"^## (.+)$", text, re.M)
    assert headings[0] == "Writing a third-party controller", headings
    assert headings.index("Frames") < headings.index("QoS, rates and stamps") < headings.index("The topics")
    assert not re.search(r"\bused to\b|\bno longer\b|\bformerly\b", text)       # no history of the code
    # the plant's behaviour and the recording live on their own pages
    assert "## Stepping" in (DOCS / "plant.md").read_text() and "Time and stepping" not in text
    assert "bag_recorder" in (DOCS / "recordings.md").read_text() and "## Recording" not in text


def test_every_metric_is_its_definition():
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 60.0})
    run = run_closed_loop(cfg)
    m = compute_metrics(run.t, run.x, run.u, run.h)
    assert tuple(m) == METRIC_KEYS == tuple(METRIC_DEFINITIONS)
    t, x, u, h = run.t, run.x, run.u, run.h
    last = t >= t[-1] - FINAL_WINDOW_S
    for key, sl in (("final_position_error_m", slice(0, 3)), ("final_velocity_error_mps", slice(6, 9)),
                    ("final_attitude_error_mrp", slice(3, 6)), ("final_angular_rate_error_radps", slice(9, 12))):
        assert m[key] == pytest.approx(np.mean([np.linalg.norm(x[k, sl]) for k in np.nonzero(last)[0]]), rel=1e-12)
    assert m["final_position_error_m"] != pytest.approx(float(np.linalg.norm(x[-1, 0:3])), rel=1e-3)  # not the end
    for key, sl, bound in (("settle_time_position_0p1m_s", slice(0, 3), 0.1),
                           ("settle_time_position_0p01m_s", slice(0, 3), 0.01),
                           ("settle_time_attitude_1e-3_s", slice(3, 6), 1e-3)):
        below = [np.linalg.norm(x[k, sl]) < bound for k in range(len(t))]
        first = next((t[k] for k in range(len(t)) if all(below[k:])), None)
        assert m[key] == (None if first is None else pytest.approx(first, abs=1e-9)), key
    dt = np.diff(t)
    assert m["force_impulse_Ns"] == pytest.approx(sum(np.linalg.norm(u[k, 0:3]) * dt[k] for k in range(len(dt))))
    assert m["torque_impulse_Nms"] == pytest.approx(sum(np.linalg.norm(u[k, 3:6]) * dt[k] for k in range(len(dt))))
    assert m["peak_force_N"] == pytest.approx(np.abs(u[:, 0:3]).max(axis=0).tolist())
    assert m["h_fraction"] == pytest.approx({"nn_only": np.mean(h <= 0), "blend": np.mean((h > 0) & (h < 1)),
                                             "robust_only": np.mean(h >= 1)})
    assert m["diverged_at_s"] is None


@pytest.mark.ros
def test_a_real_run_writes_only_the_keys_the_contract_lists(workspace, tmp_path):
    """A recorded lockstep run over DDS: every key of every status seen, of the results and of run.json is listed."""
    from ros_harness import Listener, fresh_domain, run_system

    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 20.0})
    domain = fresh_domain()
    listener = Listener(domain, controller_status=True, name="contract_listener")
    try:
        out = run_system(cfg, out_dir=tmp_path / "run", domain_id=domain, ws=workspace, timeout_s=180, record=True)
    finally:
        listener.close()
    assert out.exit_code() == 0 and out.results["complete"]
    seen = {"plant": set(), "estimator": set(), "recorder": set(), "step": set(), "counters": set()}
    for store, key in ((listener.plant_status, "plant"), (listener.estimator_status, "estimator"),
                       (listener.recorder_status, "recorder")):
        for _, values in store:
            seen[key] |= set(values)
    for _, _, values in listener.controller_status:
        seen["step" if "h" in values else "counters"] |= set(values)
    assert all(seen.values()), {k: len(v) for k, v in seen.items()}      # every kind of status was heard
    tables = {"plant": PLANT_STATUS_KEYS, "estimator": ESTIMATOR_STATUS_KEYS, "recorder": RECORDER_STATUS_KEYS,
              "step": STEP_STATUS_KEYS, "counters": COUNTERS_STATUS_KEYS}
    for kind, keys in seen.items():
        assert not tables[kind].undocumented(keys), (kind, tables[kind].undocumented(keys))
    assert not RESULTS_KEYS.undocumented(out.results), RESULTS_KEYS.undocumented(out.results)
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert not RUN_JSON_KEYS.undocumented(record), RUN_JSON_KEYS.undocumented(record)
    assert {"command", "domain_id", "pids", "exit_codes", "started_utc", "ended_utc", "git_commit"} <= set(record)
    assert record["domain_id"] == domain and set(record["exit_codes"]) == set(record["pids"])
    assert all(c == 0 for c in record["exit_codes"].values()) and record["end_reason"] == "completed"
