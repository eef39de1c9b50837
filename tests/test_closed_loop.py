"""The paper's claims on its §5 scenario, for both gain sets and every variant (in-process loop)."""
import numpy as np
import pytest

from rvd.params.scenario import load_scenario
from rvd.sim.closed_loop import run_closed_loop
from rvd.sim.metrics import compute_metrics

ADAPTIVE = ("full", "robust", "nn")


@pytest.fixture(scope="module")
def runs():
    out = {}
    for gains in ("29", "30"):
        for variant in ADAPTIVE + ("nominal",):
            r = run_closed_loop(load_scenario(None, controller={"variant": variant, "gains": gains}))
            out[gains, variant] = (r, compute_metrics(r.t, r.x, r.u, r.h))
    return out


@pytest.mark.parametrize("gains,limit_s", [("29", 80.0), ("30", 60.0)])
@pytest.mark.parametrize("variant", ADAPTIVE)
def test_adaptive_variants_reach_0p1m_in_time(runs, gains, limit_s, variant):
    m = runs[gains, variant][1]
    assert m["settle_time_position_0p1m_s"] is not None and m["settle_time_position_0p1m_s"] <= limit_s


@pytest.mark.parametrize("variant", ADAPTIVE)
def test_gains_30_need_more_peak_force(runs, variant):
    assert max(runs["30", variant][1]["peak_force_N"]) > max(runs["29", variant][1]["peak_force_N"])


@pytest.mark.parametrize("gains", ["29", "30"])
def test_nominal_law_keeps_an_offset_adaptive_laws_remove_it(runs, gains):
    nominal = runs[gains, "nominal"][1]["final_position_error_m"]
    r = runs[gains, "nominal"][0]
    tail = np.linalg.norm(r.x[r.t >= r.t[-1] - 40.0, 0:3], axis=1)
    assert nominal > 0.1 and tail.std() < 0.2 * tail.mean()         # settled at a steady offset
    for v in ADAPTIVE:
        assert runs[gains, v][1]["final_position_error_m"] * 5.0 <= nominal


def test_full_controller_uses_all_three_regions(runs):
    hf = runs["29", "full"][1]["h_fraction"]
    assert hf["robust_only"] > 0 and hf["blend"] > 0 and hf["nn_only"] > 0.5


def test_runs_are_deterministic(runs):
    r = run_closed_loop(load_scenario(None))
    assert np.array_equal(r.x, runs["29", "full"][0].x)
