"""The target orbit against Basilisk (optional: runs where the ``bsk`` package is installed).

Basilisk's ``spacecraft`` module with a point-mass Earth of the same mu (no SPICE) propagates
the target from the same initial ECI state with its own RK4 at 0.5 s; the Kepler solution of
:mod:`rvd.dynamics.orbit` must agree at several times over one and a half orbits.
"""
import numpy as np
import pytest

from rvd.dynamics.orbit import KeplerOrbit
from rvd.params.scenario import ScenarioConfig

pytest.importorskip("Basilisk", reason="Basilisk (pip install bsk) is not installed: optional check")


def test_kepler_orbit_matches_basilisk():
    from Basilisk.simulation import spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros, simIncludeGravBody

    orbit = KeplerOrbit.from_config(ScenarioConfig().orbit)
    sim = SimulationBaseClass.SimBaseClass()
    sim.CreateNewProcess("proc").addTask(sim.CreateNewTask("task", macros.sec2nano(0.5)))
    sc = spacecraft.Spacecraft()
    sc.ModelTag = "target"
    sim.AddModelToTask("task", sc)
    grav = simIncludeGravBody.gravBodyFactory()
    earth = grav.createEarth()
    earth.isCentralBody = True
    earth.mu = orbit.mu
    grav.addBodiesTo(sc)
    r0, v0 = orbit.eci_state(0.0)
    sc.hub.r_CN_NInit = r0.tolist()
    sc.hub.v_CN_NInit = v0.tolist()
    rec = sc.scStateOutMsg.recorder(macros.sec2nano(500.0))
    sim.AddModelToTask("task", rec)
    sim.InitializeSimulation()
    sim.ConfigureStopTime(macros.sec2nano(14000.0))
    sim.ExecuteSimulation()
    times = rec.times() * macros.NANO2SEC
    worst = 0.0
    for t, r_bsk, v_bsk in zip(times, rec.r_BN_N, rec.v_BN_N):
        r, v = orbit.eci_state(t)
        worst = max(worst, np.linalg.norm(r - r_bsk))
        assert np.linalg.norm(v - v_bsk) < 1e-5
    print(f"worst position difference to Basilisk over {times[-1]:.0f} s: {worst:.3e} m")
    assert len(times) > 20 and worst < 1e-4
