#!/usr/bin/env python3
"""Basilisk's Monte Carlo framework on a 200 s scenario, for the ratio in bench_mc.py (needs ``bsk``).

Not a dependency: ``pip install bsk`` into the venv to measure it. The simulation is Basilisk's
attitude-feedback tutorial set-up (spacecraft hub with two-body Earth gravity, RK4 at 0.01 s; an
inertial3D guidance, attTrackingError and mrpFeedback at 0.1 s through extForceTorque), 200 s, the
state message retained at 1 Hz; dispersions as ANCHORS.md: initial position +-10 %, mass +-5 %;
``Controller`` with a process pool, as shipped (its 1 s sleep per retained run included).
``--sim-only``: the same simulation without the framework, one process (runs/min per core).

    python scripts/bench_bsk.py [--runs 40] [--workers 2]      # prints runs/min
    python scripts/bench_bsk.py --sim-only [--runs 10]
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time

import numpy as np

R0 = [6778137.0 + 20.0, 10.0, -10.0]           # [m] eci: the pursuer 24.5 m from a 400 km orbit point
V0 = [0.0, 7668.56, 0.0]                        # [m/s]


def create_sim():
    from Basilisk.architecture import messaging
    from Basilisk.fswAlgorithms import attTrackingError, inertial3D, mrpFeedback
    from Basilisk.simulation import extForceTorque, simpleNav, spacecraft
    from Basilisk.utilities import SimulationBaseClass, macros, simIncludeGravBody

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("dyn")
    proc.addTask(sim.CreateNewTask("dynTask", macros.sec2nano(0.01)))
    proc.addTask(sim.CreateNewTask("fswTask", macros.sec2nano(0.1)))
    sc = spacecraft.Spacecraft()
    sc.ModelTag = "pursuer"
    sc.hub.mHub = 60.0
    sc.hub.IHubPntBc_B = [[4.35, 0.0, 0.0], [0.0, 4.337, 0.0], [0.0, 0.0, 3.664]]
    sc.hub.r_CN_NInit = R0
    sc.hub.v_CN_NInit = V0
    sc.hub.sigma_BNInit = [[-0.3], [-0.4], [0.2]]
    sc.hub.omega_BN_BInit = [[0.0], [0.0], [0.0]]
    grav = simIncludeGravBody.gravBodyFactory()
    earth = grav.createEarth()
    earth.isCentralBody = True
    grav.addBodiesTo(sc)
    sim.AddModelToTask("dynTask", sc)
    ext = extForceTorque.ExtForceTorque()
    sc.addDynamicEffector(ext)
    sim.AddModelToTask("dynTask", ext)
    nav = simpleNav.SimpleNav()
    nav.scStateInMsg.subscribeTo(sc.scStateOutMsg)
    sim.AddModelToTask("dynTask", nav)
    guid = inertial3D.inertial3D()
    guid.sigma_R0N = [0.0, 0.0, 0.0]
    sim.AddModelToTask("fswTask", guid)
    err = attTrackingError.attTrackingError()
    err.attNavInMsg.subscribeTo(nav.attOutMsg)
    err.attRefInMsg.subscribeTo(guid.attRefOutMsg)
    sim.AddModelToTask("fswTask", err)
    ctrl = mrpFeedback.mrpFeedback()
    ctrl.guidInMsg.subscribeTo(err.attGuidOutMsg)
    cfg = messaging.VehicleConfigMsgPayload(ISCPntB_B=[4.35, 0, 0, 0, 4.337, 0, 0, 0, 3.664])
    sim.vcMsg = messaging.VehicleConfigMsg().write(cfg)
    ctrl.vehConfigInMsg.subscribeTo(sim.vcMsg)
    ctrl.K, ctrl.Ki, ctrl.P = 3.5, -1.0, 30.0
    sim.AddModelToTask("fswTask", ctrl)
    ext.cmdTorqueInMsg.subscribeTo(ctrl.cmdTorqueOutMsg)
    rec = sc.scStateOutMsg.recorder(macros.sec2nano(1.0))          # retained at 1 Hz
    sim.AddModelToTask("dynTask", rec)
    sim.msgRecList = {"scStateOutMsg": rec}
    sim.scObject = sc
    sim.keep = (grav, ext, nav, guid, err, ctrl)
    return sim


def execute(sim):
    from Basilisk.utilities import macros
    sim.InitializeSimulation()
    sim.ConfigureStopTime(macros.sec2nano(200.0))
    sim.ExecuteSimulation()


def basilisk_runs_per_min(runs: int = 40, workers: int = 2) -> float:
    from Basilisk.utilities.MonteCarlo.Controller import Controller
    from Basilisk.utilities.MonteCarlo.Dispersions import UniformDispersion, UniformVectorDispersion
    from Basilisk.utilities.MonteCarlo.RetentionPolicy import RetentionPolicy
    tmp = tempfile.mkdtemp(prefix="bsk_mc_")
    try:
        mc = Controller()
        mc.setSimulationFunction(create_sim)
        mc.setExecutionFunction(execute)
        mc.setExecutionCount(runs)
        mc.setThreadCount(workers)
        mc.setVerbose(False)
        mc.setShowProgressBar(False)
        mc.setArchiveDir(tmp + "/mc")
        r0 = np.array(R0)
        mc.addDispersion(UniformVectorDispersion("scObject.hub.r_CN_NInit", bounds=[-0.1 * abs(r0).max(),
                                                                                     0.1 * abs(r0).max()]))
        mc.addDispersion(UniformDispersion("scObject.hub.mHub", bounds=[57.0, 63.0]))
        rp = RetentionPolicy(rate=1_000_000_000)
        rp.addMessageLog("scStateOutMsg", ["r_BN_N", "sigma_BN"])
        mc.addRetentionPolicy(rp)
        t0 = time.perf_counter()
        failed = mc.executeSimulations()
        wall = time.perf_counter() - t0
        if failed:
            raise RuntimeError(f"Basilisk runs failed: {failed}")
        return round(runs / wall * 60.0, 1)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def basilisk_sim_runs_per_min(runs: int = 10) -> float:
    """The simulation alone, one process, no framework (no dispersion, retention or sleep): runs/min per core."""
    walls = []
    for _ in range(runs):
        t0 = time.perf_counter()
        execute(create_sim())
        walls.append(time.perf_counter() - t0)
    return round(60.0 / float(np.median(walls)), 1)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sim-only", action="store_true",
                    help="time the simulation alone (runs/min on one core, median of --runs)")
    a = ap.parse_args()
    print(basilisk_sim_runs_per_min(a.runs) if a.sim_only else basilisk_runs_per_min(a.runs, a.workers))
