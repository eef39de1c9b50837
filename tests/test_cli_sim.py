"""The ``rvd-sim`` console script end to end (as a user runs it)."""
import json
import subprocess
import sys
from pathlib import Path

from rvd.sim.metrics import METRIC_KEYS

RVD_SIM = [str(Path(sys.executable).parent / "rvd-sim")]


def test_rvd_sim_writes_metrics_and_figures(tmp_path):
    out = subprocess.run(RVD_SIM + ["--gains", "30", "--controller", "robust", "--duration", "30",
                                    "--json", str(tmp_path / "m.json"), "--plots", str(tmp_path / "fig")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "final_position_error_m" in out.stdout and "robust, gains (30)" in out.stdout
    m = json.loads((tmp_path / "m.json").read_text())
    assert set(m) == set(METRIC_KEYS)
    assert m["h_fraction"]["robust_only"] == 1.0 and len(m["peak_force_N"]) == 3
    figs = sorted(p.name for p in (tmp_path / "fig").glob("*.png"))
    for name in ("fig2_translation_0.png", "fig3_rotation_0.png", "fig4_approximation_error_0.png",
                 "fig7_compare_r.png", "fig8_compare_sigma.png", "fig9_compare_v.png", "fig10_compare_omega.png"):
        assert name in figs
    assert all((tmp_path / "fig" / f).stat().st_size > 10000 for f in figs)


def test_rvd_sim_reads_a_config_file_and_rejects_bad_ones(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text("/**:\n  ros__parameters:\n    scenario:\n      timing: {duration_s: 5.0}\n"
                    "      controller: {variant: nominal}\n")
    out = subprocess.run(RVD_SIM + ["--config", str(good), "--json", str(tmp_path / "m.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "m.json").read_text())["h_fraction"] is None
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    scenario:\n      spacecraft: {mass_kg: 0.0}\n")
    out = subprocess.run(RVD_SIM + ["--config", str(bad)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "scenario.spacecraft.mass_kg" in out.stderr
