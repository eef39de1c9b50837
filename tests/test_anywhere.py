"""Docking anywhere on the orbit: the coverage and h-exit metrics, and the ``anywhere`` variant (D75-D79).

What is validated and why:

* the new metrics are their definitions (``rvd.sim.metrics.METRIC_DEFINITIONS``): h_exit_s and
  coverage_exit_s recomputed by brute force on a series built to have a short dip (shorter than the
  dwell) before the real exit; c_k recomputed from §2.2 with the network input built here from its
  definition (χ = [x1, x2, ν] for ``full``, [x1, x2, cos ν, sin ν] for ``anywhere``);
* the paper's controller over one full orbit says that it gave way: h leaves 0 (h_exit_s) and acts
  over most of the orbit, while its basis still covers the input (the cause is D14's |ν| bound);
* ``anywhere`` over one full orbit from perigee holds ‖r‖ < 1 cm and ‖σ‖ < 1e-3 from 120 s to the end,
  h never leaves 0 once settled; on the paper's scenario it meets the paper's claims no worse than
  ``full`` (final errors no larger with both gain sets, ‖r‖ < 0.1 m and ‖σ‖ < 1e-3 within 60 s, gains (30)
  faster with more peak force);
* a 30-run campaign of examples/campaign_anywhere_nu0.yaml (ν(0) uniform on the orbit): every run of
  ``anywhere`` docks and holds; ``full`` on the same draws does not (the test can fail);
* a bad ``phase_nodes`` is refused with the field's name.
"""
from pathlib import Path

import numpy as np
import pytest

from rvd.base.yamlio import load as load_yaml
from rvd.campaign.runner import run_local
from rvd.campaign.spec import Criterion, parse_campaign
from rvd.control.rbfnn import RBFNetwork
from rvd.dynamics.orbit import KeplerOrbit, TargetState
from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.sim.compiled import run_compiled
from rvd.sim.metrics import COVERAGE_THRESHOLD, EXIT_DWELL_S, compute_metrics, first_exit, network_coverage

ROOT = Path(__file__).resolve().parents[1]
ORBIT_S = 9483.0
HOLD = [Criterion("settle_time_position_0p01m_s", "le", 120.0), Criterion("settle_time_attitude_1e-3_s", "le", 120.0)]


def _brute_exit(t, held, dwell):
    """The definition, sample by sample: the first k with held False after a span [j, k) of held, t_k - t_j >= dwell."""
    for k in range(len(held)):
        if held[k]:
            continue
        j = k
        while j > 0 and held[j - 1]:
            j -= 1
        if j < k and t[k] - t[j] >= dwell:
            return t[k]
    return None


def test_exit_metrics_are_their_definitions():
    t = np.arange(0.0, 100.01, 0.5)
    h = np.ones(len(t) - 1)
    h[(t[:-1] >= 10.0) & (t[:-1] < 15.0)] = 0.0            # a dip shorter than the dwell: not the exit
    h[(t[:-1] >= 20.0) & (t[:-1] < 60.0)] = 0.0            # in charge for 40 s ...
    h[(t[:-1] >= 60.0) & (t[:-1] < 61.0)] = 0.25           # ... then the blend: the exit at 60 s
    h[t[:-1] >= 61.0] = 0.0
    cov = np.where((t >= 30.0) & (t < 70.0), 0.9, 0.2)
    x, u = np.zeros((len(t), 12)), np.zeros((len(t) - 1, 6))
    m = compute_metrics(t, x, u, h, coverage=cov)
    assert m["h_exit_s"] == _brute_exit(t, h <= 0.0, EXIT_DWELL_S) == 60.0
    assert m["h_active_fraction"] == pytest.approx(np.mean(h > 0.0))
    assert m["coverage_exit_s"] == _brute_exit(t, cov >= COVERAGE_THRESHOLD, EXIT_DWELL_S) == 70.0
    assert m["uncovered_fraction"] == pytest.approx(np.mean(cov < COVERAGE_THRESHOLD))
    assert m["coverage_min"] == 0.2
    assert first_exit(t, np.ones(len(t), bool)) is None and first_exit(t, np.zeros(len(t), bool)) is None
    none = compute_metrics(t, x, u, np.full(len(t) - 1, np.nan))
    assert none["h_exit_s"] is none["h_active_fraction"] is none["coverage_exit_s"] is none["coverage_min"] is None


@pytest.mark.parametrize("variant", ["full", "anywhere"])
def test_coverage_is_the_largest_activation_at_the_networks_input(variant):
    cfg = ScenarioConfig().with_overrides(controller={"variant": variant}, orbit={"true_anomaly0_rad": 2.0},
                                          timing={"duration_s": 30.0})
    run = run_compiled(cfg)
    c = network_coverage(cfg, run.t, run.x)
    net = RBFNetwork.for_variant(cfg.network, variant)
    orbit = KeplerOrbit.from_config(cfg.orbit)
    for k in range(0, len(run.t), 29):
        nu = TargetState.from_eci(*orbit.eci_state(run.t[k]), orbit.mu).nu
        chi = np.concatenate([run.x[k], [np.cos(nu), np.sin(nu)] if variant == "anywhere" else [nu]])
        y = cfg.network.iota * chi / np.linalg.norm(chi)
        assert c[k] == pytest.approx(net.phi(y).max(), rel=1e-9)
    assert network_coverage(cfg.with_overrides(controller={"variant": "nominal"}), run.t, run.x) is None


@pytest.mark.parametrize("variant", ["full", "anywhere"])
def test_coverage_is_the_largest_activation_bit_for_bit(variant):
    """rvd.sim.metrics._coverage takes one exponential of the smallest exponent: for a finite state the number
    max_i phi_i(y) is, to the bit; NaN for a state that is not finite (NaN or infinite), as max(rbf_phi) gives."""
    from rvd.control.backstepping import BacksteppingController, network_input
    from rvd.control.rbfnn import rbf_phi
    from rvd.dynamics.orbit import target_array_into, target_params

    cfg = ScenarioConfig().with_overrides(controller={"variant": variant}, timing={"duration_s": 30.0})
    run = run_compiled(cfg)
    x = run.x.copy()
    x[7, 3] = np.nan
    x[9, 0] = np.inf
    c = network_coverage(cfg, run.t, x)
    p = BacksteppingController(cfg).params
    tp, tgt, y = target_params(KeplerOrbit.from_config(cfg.orbit)), np.empty(6), np.empty(p.centres.shape[1])
    for k in range(len(run.t)):
        target_array_into(run.t[k], tp, tgt)
        network_input(p, x[k], tgt, y)
        peak = rbf_phi(y, p.centres, p.inv_eta2).max()
        assert (np.isnan(c[k]) and np.isnan(peak)) if k in (7, 9) else c[k] == peak, (k, c[k], peak)


def _orbit(variant):
    cfg = ScenarioConfig().with_overrides(controller={"variant": variant}, timing={"duration_s": ORBIT_S})
    run = run_compiled(cfg)
    return run, run.metrics(network_coverage(cfg, run.t, run.x))


def test_the_papers_controller_over_an_orbit_says_it_gave_way():
    run, m = _orbit("full")
    assert m["h_exit_s"] is not None and 200.0 < m["h_exit_s"] < 2000.0
    assert m["h_active_fraction"] > 0.5
    assert m["coverage_exit_s"] is None and m["coverage_min"] >= COVERAGE_THRESHOLD  # the basis still covers y
    assert np.linalg.norm(run.x[run.t >= 120.0, 0:3], axis=1).max() > 0.05


def test_anywhere_holds_over_a_full_orbit_and_matches_the_paper_on_its_scenario():
    run, m = _orbit("anywhere")
    late = run.t >= 120.0
    assert np.linalg.norm(run.x[late, 0:3], axis=1).max() < 0.01
    assert np.linalg.norm(run.x[late, 3:6], axis=1).max() < 1e-3
    assert m["h_exit_s"] is None and m["coverage_exit_s"] is None
    m = {(v, g): run_compiled(ScenarioConfig().with_overrides(controller={"variant": v, "gains": g})).metrics()
         for v in ("full", "anywhere") for g in ("29", "30")}
    for g in ("29", "30"):                        # the paper's claims (§5), no worse than full
        mine, paper = m["anywhere", g], m["full", g]
        for key in ("final_position_error_m", "final_attitude_error_mrp"):
            assert mine[key] <= paper[key], (g, key, mine[key], paper[key])
        assert mine["settle_time_position_0p1m_s"] <= 60.0 and mine["settle_time_attitude_1e-3_s"] <= 60.0
    assert m["anywhere", "30"]["settle_time_position_0p1m_s"] < m["anywhere", "29"]["settle_time_position_0p1m_s"]
    assert max(m["anywhere", "30"]["peak_force_N"]) > max(m["anywhere", "29"]["peak_force_N"])


def test_a_campaign_over_the_orbit_docks_everywhere_with_anywhere_only():
    doc = load_yaml(ROOT / "examples" / "campaign_anywhere_nu0.yaml")
    rows = {}
    for variant in ("anywhere", "full"):
        doc["base"]["/**"]["ros__parameters"]["scenario"]["controller"]["variant"] = variant
        camp = parse_campaign(doc, ROOT / "examples", f"nu0_{variant}")
        rows[variant] = [r.row for r in run_local(camp, range(30), workers=1)]
    nus = [r["scenario.orbit.true_anomaly0_rad"] for r in rows["anywhere"]]
    assert min(nus) < -2.5 and max(nus) > 2.5                   # the draws span the orbit
    assert all(r["status"] == "ok" and all(c.met(r[c.column]) for c in HOLD) for r in rows["anywhere"])
    assert sum(r["status"] == "ok" for r in rows["full"]) < 27
    assert all(r["h_exit_s"] is None for r in rows["anywhere"])


def test_bad_phase_nodes_are_refused():
    with pytest.raises(ConfigError, match="scenario.network.phase_nodes"):
        ScenarioConfig().with_overrides(controller={"variant": "anywhere"}, network={"nodes": 40})
    ScenarioConfig().with_overrides(network={"nodes": 40})            # full: phase_nodes does not apply
    with pytest.raises(ConfigError, match="scenario.network.phase_nodes"):
        ScenarioConfig().with_overrides(network={"phase_nodes": -1})
