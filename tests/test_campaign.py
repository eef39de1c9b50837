"""``rvd-mc`` end to end, as a user runs it (subprocesses), on short runs of the paper scenario.

What is validated and why:

* the run table is the same run for run with 1 worker, 2 workers and the Dask engine (a
  ``LocalCluster`` of worker processes on 127.0.0.1): a run's draw depends on (seed, i) only; only
  the wall times differ;
* a campaign interrupted with SIGINT (a real ``rvd-mc run`` process) keeps the runs it finished, and
  ``--resume`` then gives the table and retained series of an uninterrupted campaign;
* ``rvd-mc extract`` writes a parameter file with which ``rvd-sim --config`` reproduces the row's
  metrics bit for bit (estimator noise and per-run estimator seed included);
* the statistics recomputed here from ``runs.parquet`` alone (pyarrow, numpy, scipy) equal
  ``summary.json``; pandas and polars read the table directly;
* runs that diverge, raise or pass the wall-time limit are recorded with their status and reason and
  the campaign completes; ``--runs N`` is the first N runs of the same draws;
* ``rvd-mc compare`` pairs two campaigns on the same draws and refuses different draws.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from scipy import stats

BIN = Path(sys.executable).parent
MC, SIM = str(BIN / "rvd-mc"), str(BIN / "rvd-sim")
ENV = dict(os.environ, RVD_PROGRESS="lines")

BASE = {"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 10.0}}}},
        "state_estimator": {"ros__parameters": {"estimator": {"position_noise_m": 0.005,
                                                              "attitude_noise_rad": 0.002}}}}
DISPERSIONS = {
    "scenario.initial_state.r_m": {"dist": "box", "half_width": 5.0, "mode": "offset"},
    "scenario.initial_state.sigma": {"dist": "attitude", "mode": "offset",
                                     "angle": {"dist": "uniform", "low": 0.0, "high": 0.5}},
    "scenario.spacecraft.mass_kg": {"dist": "normal", "mean": 60.0, "std": 3.0, "low": 50.0, "high": 70.0},
    "scenario.disturbance.force_amplitude_N": {"dist": "loguniform", "low": 0.5, "high": 2.0, "mode": "scale",
                                               "common": True},
    "scenario.controller.variant": {"dist": "choice", "values": ["full", "robust", "nn", "nominal"]},
}
CRITERIA = {"final_position_error_m": {"lt": 19.0}, "peak_force_N_0": {"le": 1000.0}}  # 10 s runs: both occur


def campaign(tmp_path, name="c.yaml", **over) -> Path:
    doc = {
        "runs": 12,
        "seed": 7,
        "base": BASE,
        "dispersions": DISPERSIONS,
        "criteria": {"final_position_error_m": {"lt": 25.0}},
        "retain": {"period_s": 1.0},
    }
    doc.update(over)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def mc(*args, check=True, timeout=300):
    out = subprocess.run([MC, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=ENV)
    if check:
        assert out.returncode == 0, out.stderr
    return out


def table(d: Path) -> dict:
    return pq.read_table(d / "runs.parquet").to_pydict()


def same_runs(a: dict, b: dict):
    """Equal run for run in every column but the wall time."""
    assert set(a) == set(b)
    for k in a:
        if k != "wall_s":
            assert a[k] == b[k], k


def test_tables_equal_for_1_and_2_workers_and_dask(tmp_path):
    from distributed import LocalCluster

    c = campaign(tmp_path)
    mc("run", c, "--out", tmp_path / "w1", "--workers", 1)
    mc("run", c, "--out", tmp_path / "w2", "--workers", 2)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:  # worker processes on loopback
        mc("run", c, "--out", tmp_path / "dask", "--engine", "dask", "--scheduler", cluster.scheduler_address)
    t1 = table(tmp_path / "w1")
    assert t1["run"] == list(range(12)) and len(set(t1["scenario.initial_state.r_m_0"])) == 12
    assert set(t1["scenario.controller.variant"]) > {"full"}  # the choice varies
    same_runs(t1, table(tmp_path / "w2"))
    same_runs(t1, table(tmp_path / "dask"))
    s1, s2 = (np.load(tmp_path / d / "series.npy") for d in ("w1", "dask"))
    assert s1.shape == (12, 5, 11) and np.array_equal(s1, s2, equal_nan=True)
    prov = yaml.safe_load((tmp_path / "w1" / "campaign.yaml").read_text())["provenance"]
    assert prov["numpy"] == np.__version__ and prov["git_commit"]
    # the first N runs of the same draws
    mc("run", c, "--out", tmp_path / "first5", "--runs", 5, "--workers", 1)
    t5 = table(tmp_path / "first5")
    same_runs(t5, {k: v[:5] for k, v in t1.items()})


def test_resume_after_sigint_equals_an_uninterrupted_campaign(tmp_path):
    base = {"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 40.0}}}}}
    c = campaign(tmp_path, runs=240, base=base)         # ~1 s of runs: SIGINT lands in the middle
    mc("run", c, "--out", tmp_path / "full", "--workers", 2)
    out = tmp_path / "cut"
    p = subprocess.Popen(
        [MC, "run", str(c), "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    journal = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (
        journal.exists() and len(journal.read_text().splitlines()) >= 5
    ):
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
    done = len(journal.read_text().splitlines())
    assert 5 <= done < 240, done  # interrupted in the middle
    assert len(table(out)["run"]) == done  # the table of what finished
    mc("run", c, "--out", out, "--workers", 2, "--resume")
    same_runs(table(out), table(tmp_path / "full"))
    assert np.array_equal(
        np.load(out / "series.npy"), np.load(tmp_path / "full" / "series.npy"), equal_nan=True
    )
    sessions = json.loads((out / "sessions.json").read_text())
    assert len(sessions) == 2 and sum(s["runs"] for s in sessions) == 240


def test_extracted_run_reproduces_its_row_with_rvd_sim(tmp_path):
    c = campaign(tmp_path, runs=4)
    mc("run", c, "--out", tmp_path / "d", "--workers", 1)
    rows = table(tmp_path / "d")
    for i in (1, 3):
        f = tmp_path / f"run{i}.yaml"
        mc("extract", tmp_path / "d", "--run", i, "-o", f)
        doc = yaml.safe_load(f.read_text())
        assert doc["state_estimator"]["ros__parameters"]["estimator"]["seed"] == rows["estimator.seed"][i]
        out = subprocess.run(
            [SIM, "--config", str(f), "--json", str(tmp_path / f"m{i}.json")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode in (0, 4), out.stderr
        m = json.loads((tmp_path / f"m{i}.json").read_text())
        for k, v in m.items():
            if isinstance(v, list):
                assert [rows[f"{k}_{j}"][i] for j in range(3)] == v, k
            elif isinstance(v, dict):
                assert {r: rows[f"h_fraction_{r}"][i] for r in v} == v
            elif k == "h_fraction":
                assert rows["h_fraction_nn_only"][i] is None
            else:
                assert rows[k][i] == v, k  # bit for bit
    assert mc("extract", tmp_path / "d", "--run", 4, "-o", tmp_path / "x.yaml", check=False).returncode == 2


def test_statistics_from_the_table_alone_equal_the_summary(tmp_path):
    c = campaign(tmp_path, runs=30, criteria=CRITERIA)
    mc("run", c, "--out", tmp_path / "d")
    mc("report", tmp_path / "d")
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    t = pq.read_table(tmp_path / "d" / "runs.parquet")
    status = np.array(t.column("status").to_pylist())
    err = np.array([np.nan if v is None else v for v in t.column("final_position_error_m").to_pylist()])
    peak = np.array([np.nan if v is None else v for v in t.column("peak_force_N_0").to_pylist()])
    ok = (err < 19.0) & (peak <= 1000.0)
    assert np.array_equal(status == "ok", ok) and 0 < ok.sum() < 30  # both outcomes occur
    k = int(ok.sum())
    assert s["runs"] == 30 and s["succeeded"] == k and s["success_rate"] == k / 30
    ci = stats.binomtest(k, 30).proportion_ci(0.95, method="exact")
    assert s["success_ci95"] == pytest.approx([ci.low, ci.high], rel=1e-12)
    assert s["percentiles"]["settle_time_position_0p1m_s"]["n"] == 0  # never defined in 10 s
    for col in ("final_position_error_m", "peak_force_N_1", "force_impulse_Ns", "final_attitude_error_mrp"):
        v = np.array([x for x in t.column(col).to_pylist() if x is not None])
        want = {f"p{q}": np.percentile(v, q) for q in (50, 90, 99)} | {"max": v.max()}
        got = s["percentiles"][col]
        for key, val in want.items():
            assert got[key] == pytest.approx(val, rel=1e-12), (col, key)
    assert s["wall_s"] > 0 and set(s) >= {
        "runs",
        "succeeded",
        "success_rate",
        "success_ci95",
        "percentiles",
        "wall_s",
    }
    html = (tmp_path / "d" / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "rvd-mc extract" in html and 'src="http' not in html
    import pandas
    import polars

    assert pandas.read_parquet(tmp_path / "d" / "runs.parquet").shape == (30, t.num_columns)
    assert polars.read_parquet(tmp_path / "d" / "runs.parquet").shape == (30, t.num_columns)


def test_diverging_raising_and_overlong_runs_are_recorded_and_the_campaign_completes(tmp_path):
    disp = {
        "scenario.divergence.max_position_m": {"dist": "choice", "values": [1.0e5, 20.0]},
        "plant_sim.command_lag_s": {"dist": "choice", "values": [0.0, 50.0]},
    }
    c = campaign(tmp_path, runs=16, dispersions=disp)
    mc("run", c, "--out", tmp_path / "d", "--workers", 2)
    t = table(tmp_path / "d")
    st = dict(
        zip(
            t["run"],
            zip(
                t["status"],
                t["reason"],
                t["scenario.divergence.max_position_m"],
                t["plant_sim.command_lag_s"],
            ),
        )
    )
    assert len(st) == 16
    for status, reason, limit, lag in st.values():
        if lag == 50.0:  # 500 steps of lag in a 100-step run: the run raises
            assert status == "error" and "command_lag_s" in reason and "500 control periods" in reason
        elif limit == 20.0:  # the initial |r| (24.5 m) is beyond the limit
            assert status == "diverged" and "|r|" in reason
        else:
            assert status == "ok"
    assert {s for s, *_ in st.values()} == {"ok", "error", "diverged"}
    i = next(r for r, v in st.items() if v[0] == "diverged")
    assert t["final_position_error_m"][i] is None and t["diverged_at_s"][i] == 0.1
    c2 = campaign(
        tmp_path,
        name="slow.yaml",
        runs=3,
        wall_limit_s=1e-6,
        base={"/**": {"ros__parameters": {"scenario": {"timing": {"duration_s": 40.0}}}}},
    )
    mc("run", c2, "--out", tmp_path / "slow", "--workers", 1)
    t2 = table(tmp_path / "slow")
    assert t2["status"] == ["error"] * 3 and all("wall-time limit" in r for r in t2["reason"])


@pytest.mark.parametrize(
    "change,message",
    [
        (
            {"dispersions": {"scenario.spacecraft.mas_kg": {"dist": "uniform", "low": 50, "high": 60}}},
            "scenario.spacecraft.mas_kg: unknown parameter path "
            "(did you mean 'scenario.spacecraft.mass_kg'?)",
        ),
        (
            {"dispersions": {"scenario.spacecraft.mass_kg": {"dist": "normal", "mean": 60, "std": 5}}},
            "can leave the valid range",
        ),
        (
            {
                "dispersions": {
                    "scenario.orbit.eccentricity": {
                        "dist": "uniform",
                        "low": 0.5,
                        "high": 4.0,
                        "mode": "scale",
                    }
                }
            },
            "scenario.orbit.eccentricity: the distribution can leave the valid range",
        ),
        (
            {"dispersions": {"estimator.dropout_probability": {"dist": "uniform", "low": 0.0, "high": 1.5}}},
            "estimator.dropout_probability",
        ),
        (
            {"dispersions": {"scenario.network.nodes": {"dist": "uniform", "low": 10, "high": 20}}},
            "integer parameter",
        ),
        ({"dispersions": {"scenario.initial_state.r_m": {"dist": "ball"}}}, "needs radius"),
        (
            {"dispersions": {"scenario.initial_state.r_m": {"dist": "box", "half_width": [1.0, 2.0]}}},
            "a list of 3",
        ),
        ({"dispersions": {"scenario.spacecraft.mass_kg": {"dist": "gamma"}}}, "unknown dist 'gamma'"),
        ({"criteria": {"final_error": {"lt": 1}}}, "criteria: final_error: not a metric column"),
        ({"runz": 3}, "runz: unknown key (did you mean 'runs'?)"),
        ({"retain": {"bags": "some"}}, "retain.bags: one of none, failed, all, got 'some'"),
        ({"runs": -3}, "runs: must be an integer in [1,"),
        ({"base": "missing.yaml"}, "missing.yaml: no such file"),
        (
            {"base": {"/**": {"ros__parameters": {"scenario": {"spacecraft": {"mass_kg": -1}}}}}},
            "scenario.spacecraft.mass_kg: must be > 0",
        ),
        (   # a node section only the DDS run reads: checked all the same (demo.sh --config of an extracted run)
            {"base": {"/**": {"ros__parameters": {"scenario": {}}},
                      "plant_sim": {"ros__parameters": {"mode": "lockstpe"}}}},
            "plant_sim: mode: must be one of lockstep, realtime",
        ),
    ],
)
def test_hostile_campaign_files_are_refused_before_any_run(tmp_path, capsys, change, message):
    from rvd.cli.mc import main  # in this process: an exception would fail the test

    assert main(["run", str(campaign(tmp_path, **change)), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / "d").exists()


def test_malformed_files_and_an_occupied_directory_are_refused(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("runs: [1, 2\n")
    out = mc("run", bad, "--out", tmp_path / "d", check=False)
    assert out.returncode == 2 and "not valid YAML" in out.stderr and "Traceback" not in out.stderr
    c = campaign(tmp_path, runs=2)
    mc("run", c, "--out", tmp_path / "d2", "--workers", 1)
    out = mc("run", c, "--out", tmp_path / "d2", check=False)
    assert out.returncode == 2 and "already holds a campaign" in out.stderr
    other = campaign(tmp_path, name="other.yaml", runs=2, seed=8)
    out = mc("run", other, "--out", tmp_path / "d2", "--resume", check=False)
    assert out.returncode == 2 and "differs from the campaign" in out.stderr


def test_compare_pairs_campaigns_on_the_same_draws(tmp_path):
    disp = {k: v for k, v in DISPERSIONS.items() if k != "scenario.controller.variant"}
    for v in ("full", "nominal"):
        base = {
            "/**": {
                "ros__parameters": {
                    "scenario": {"timing": {"duration_s": 30.0}, "controller": {"variant": v}}
                }
            }
        }
        mc(
            "run",
            campaign(tmp_path, name=f"{v}.yaml", runs=12, base=base, dispersions=disp),
            "--out",
            tmp_path / v,
            "--workers",
            1,
        )
    out = mc("compare", tmp_path / "full", tmp_path / "nominal", "--json", tmp_path / "cmp.json")
    res = json.loads((tmp_path / "cmp.json").read_text())
    a, b = table(tmp_path / "full"), table(tmp_path / "nominal")
    d = np.array(b["final_position_error_m"]) - np.array(a["final_position_error_m"])
    assert res["runs"] == 12 and res["metrics"]["final_position_error_m"]["median"] == pytest.approx(
        np.median(d)
    )
    assert "final_position_error_m" in out.stdout
    mc(
        "run",
        campaign(tmp_path, name="s.yaml", runs=12, seed=99, dispersions=disp),
        "--out",
        tmp_path / "s",
        "--workers",
        1,
    )
    out = mc("compare", tmp_path / "full", tmp_path / "s", check=False)
    assert out.returncode == 2 and "not the same draws" in out.stderr


@pytest.mark.parametrize("extra,message", [(["--workers", "0"], "--workers: must be >= 1"),
                                           (["--runs", "0"], "--runs: must be >= 1"),
                                           (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler needs --engine dask"),
                                           (["--resume"], "not a campaign directory"),
                                           (["--lanes", "2"], "--lanes: only with --engine dds"),
                                           (["--controller", "pd"], "--controller: only with --engine dds"),
                                           (["--engine", "dds", "--lanes", "0"], "--lanes: must be >= 1"),
                                           (["--engine", "dds", "--workers", "2"], "--workers: not with --engine dds"),
                                           (["--engine", "dds", "--lockstep-timeout", "-1"],
                                            "--lockstep-timeout must be > 0")])
def test_bad_command_lines_are_refused(tmp_path, capsys, extra, message):
    from rvd.cli.mc import main
    assert main(["run", str(campaign(tmp_path)), "--out", str(tmp_path / "d"), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "d").exists()


def test_a_dask_scheduler_that_does_not_answer_is_one_line_and_nothing_written(tmp_path, capsys):
    from rvd.cli.mc import main
    assert main(["run", str(campaign(tmp_path)), "--out", str(tmp_path / "d"), "--engine", "dask",
                 "--scheduler", "nope://127.0.0.1:1"]) == 1
    err = capsys.readouterr().err
    assert "no Dask scheduler answers" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "d").exists()


def test_resume_goes_on_with_the_engine_the_campaign_was_started_with(tmp_path, capsys):
    """A table of two engines (or two controllers) is no campaign: --resume refuses another engine."""
    from rvd.cli.mc import main
    c = campaign(tmp_path, runs=2)
    mc("run", c, "--out", tmp_path / "d", "--workers", 1, "--runs", 1)
    assert yaml.safe_load((tmp_path / "d" / "campaign.yaml").read_text())["engine"] == {"engine": "inprocess"}
    assert main(["run", str(c), "--out", str(tmp_path / "d"), "--resume", "--engine", "dds"]) == 2
    err = capsys.readouterr().err
    assert "was started with the engine {'engine': 'inprocess'}" in err and len(err.strip().splitlines()) == 1
    assert table(tmp_path / "d")["engine"] == ["inprocess"]


def test_cdf_tick_labels_of_a_narrow_range_never_overlap():
    """A robust-law campaign's final attitude errors span 0.0031232 ... 0.0031246: its CDF's x labels ran
    into each other (issue 18); with the offset and fewer ticks, no two labels of any panel overlap."""
    from rvd.campaign import report

    rng = np.random.default_rng(1)
    table = {c: rng.uniform(1.0, 2.0, 200) for c in report.KEY_METRICS}
    table["final_attitude_error_mrp"] = 3.1234e-3 + 1e-6 * rng.uniform(size=200)
    table["force_impulse_Ns"] = 123.456 + 1e-4 * rng.uniform(size=200)
    table["settle_time_position_0p1m_s"][:20] = np.nan          # never settled
    fig = report.cdf_figure(table)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        boxes = [t.get_window_extent(renderer) for t in ax.get_xticklabels() if t.get_text()]
        assert len(boxes) >= 2, ax.get_title()
        assert not any(a.overlaps(b) for a, b in zip(boxes, boxes[1:])), ax.get_title()


def test_a_dds_row_says_why_a_run_was_altered_or_its_teardown_hung():
    """rvd.system.lanes._row_of on a finished run's outcome: an altered run (exit 6, D73) is an error row
    whose reason lists the alterations; a node ended by its teardown alarm (D87) keeps the row's status
    and is named in the reason."""
    import json as _json

    from rvd.base import exitcodes
    from rvd.campaign.spec import load_campaign
    from rvd.sim.metrics import compute_metrics
    from rvd.system.lanes import _row_of
    from rvd.system.launcher import RunOutcome

    root = Path(__file__).resolve().parents[1]
    camp = load_campaign(root / "examples" / "campaign_paper.yaml")
    K = 20
    t = np.arange(K + 1) * 0.1
    x = np.zeros((K + 1, 12))
    x[:, 0] = np.linspace(1.0, 1e-4, K + 1)
    u, h = np.zeros((K, 6)), np.zeros(K)
    flown = _json.dumps([{"node": "/adaptive_controller", "steps": K}])
    results = {"steps": K, "steps_planned": K, "command_state": np.ones(K, dtype=np.int8), "end_reason": "completed",
               "peers_by_node_json": "{}", "controllers_json": flown,
               "altered_json": _json.dumps(["/adaptive_controller: ~/reset at t = 3 s (step 30)"])}

    def outcome(codes, altered=True):
        r = dict(results, altered_json=results["altered_json"] if altered else "[]")
        return RunOutcome(out_dir=root, results=r, metrics=compute_metrics(t, x, u, h), exit_codes=codes, pids={},
                          domain_id=0)

    row = _row_of(camp, outcome({"plant_sim": exitcodes.ALTERED}))
    assert row["status"] == "error" and row["controller_node"] == "/adaptive_controller"
    assert row["reason"].startswith("/adaptive_controller: ~/reset at t = 3 s (step 30) at step 20 of 20 (exit 6")
    row = _row_of(camp, outcome({"plant_sim": 0, "state_estimator": -exitcodes.TEARDOWN_SIGNAL}, altered=False))
    assert row["status"] != "error"
    assert "state_estimator: teardown hung after the run, ended by its alarm" in row["reason"]
