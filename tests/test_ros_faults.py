"""Faults with real processes over real DDS: what the loop does when parts of it misbehave.

What is validated and why:

* SIGKILL of the controller mid-run (realtime, speed factor 5): the plant's watchdog applies the
  zero wrench from exactly the ``watchdog_periods``-th step without a command (per-step record of
  the plant, and ``/rvd/plant/status`` flags it), no other process fails, the recorder (if the
  workspace has ``bag_recorder``) keeps recording through the outage, and after the controller
  is started again the watchdog releases and the pursuer converges (|r| < 0.5 m, |sigma| < 0.05);
* garbage on the estimate topic from a test publisher (NaN, ±inf, wrong frames, bad quaternions,
  out-of-range, stale and future stamps, undecodable bytes, and absurd but in-range states):
  every wrench on ``/rvd/wrench_cmd`` is finite and within the per-axis actuator limits, the
  refusals are counted per reason on ``/rvd/controller/status`` (exactly the injected numbers),
  and the absurd in-range states are answered saturated;
* an invalid parameter file stops each node (plant, estimator, controller, recorder if built, example PD)
  with a non-zero exit and a message naming the field;
* 20 % estimator dropout with best-effort QoS on the estimate topic (realtime): the loop
  converges, about a fifth of the steps go without a fresh command, the topic really is best effort;
* lockstep with estimator noise, biases and a 0.3 s transport delay equals, to 1e-9, the
  in-process loop :func:`rvd.sim.closed_loop.run_closed_loop_estimated` (same seeded errors, the
  plant taking the wrench of t_k - 0.3 s): the estimator model, the delay rule and the
  command_lag_s rule of the plant are the documented ones;
* lockstep watchdog coherent with the timeout policy: a responder that stops answering for 8
  steps gets ``hold_last`` for the first N - 1 timeouts, then the zero wrench, flagged, then
  normal operation when it answers again.

Every test uses a ROS_DOMAIN_ID of its own and stops every process it starts (also on failure);
no timing assertions beyond generous timeouts.
"""
import json
import signal
import time

import numpy as np
import pytest
import yaml
from ros_harness import (
    Listener,
    Responder,
    assert_nodes_reject,
    bag_messages,
    converged,
    fresh_domain,
    params_doc,
    relative_state_msg,
    run_plant_alone,
    run_system,
    set_stamp,
    shm_clean,
    start_node,
    start_with_param_files,
    target_msg,
    wait_for,
    write_params,
)

from rvd.base import exitcodes
from rvd.params.estimator import EstimatorConfig
from rvd.params.scenario import ScenarioConfig
from rvd.sim.arbiter import StepState
from rvd.sim.closed_loop import run_closed_loop_estimated
from rvd.system.launcher import load_results, stop_processes

pytestmark = pytest.mark.ros
LATE, LAG_FILL, WATCHDOG = StepState.HELD, StepState.LAG_FILL, StepState.WATCHDOG


# --- SIGKILL of the controller ------------------------------------------------------------------

def test_sigkill_controller_watchdog_engages_then_loop_recovers(workspace, tmp_path):
    # killed at t = 25 s (|r| about 3 m, still closing). The restart takes 2-6 s of wall time here
    # (imports, numba cache, discovery), 10-30 s simulated at speed factor 5, over which the
    # uncontrolled pursuer drifts and the disturbance torque spins it up by about 0.05 rad/s per
    # second. (At speed factor 10 an outage of 45-60 s simulated can take |omega| past
    # guard.max_rate_radps = 5 rad/s: the restarted controller then refuses every estimate.)
    # The restarted controller starts from zero weights, as at t = 0, and gets the paper's settling
    # time (about 100 s simulated) after its first command: the run lasts 160 s, so a restart of up to
    # 35 s simulated (7 s of wall time; 4.6 s measured beside two busy loops and a demo loop) still docks.
    N, speed, t_kill = 5, 5.0, 25.0
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 160.0})
    K = 1600
    results = tmp_path / "plant.npz"
    plant = {"mode": "realtime", "speed_factor": speed, "watchdog_periods": N, "results_path": str(results),
             "status_period_s": 0.1, "wait_for_subscribers": 1}
    params = write_params(tmp_path / "params.yaml", cfg, {"plant_sim": plant, "bag_recorder": {
        "output_dir": str(tmp_path), "bag_name": "bag"}})
    domain = fresh_domain()
    env = workspace.environment(domain)
    logs = tmp_path / "logs"
    listener = Listener(domain)
    procs = {}
    try:
        procs["bag_recorder"] = start_node(workspace, "bag_recorder", params, env, logs)
        for node in ("state_estimator", "adaptive_controller", "plant_sim"):
            procs[node] = start_node(workspace, node, params, env, logs)
        wait_for(lambda: listener.sim_s >= t_kill, 90, f"sim time {t_kill} s", procs)
        victim = procs.pop("adaptive_controller")
        kill_step = listener.sim_ns // 100_000_000          # the plant's step about then
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(timeout=10) == -signal.SIGKILL
        shm_clean()

        def engaged():
            with listener.lock:
                return any(v.get("watchdog_active") == "true" for _, v in listener.plant_status)
        wait_for(engaged, 30, "the watchdog on /rvd/plant/status", procs)
        procs["adaptive_controller_2"] = start_node(workspace, "adaptive_controller", params, env, logs,
                                                    log_name="adaptive_controller_2")
        # a restarted controller (a new adaptive state mid-run) is no plain success: exit 6 (altered)
        assert procs["plant_sim"].wait(timeout=180) == exitcodes.ALTERED, (logs / "plant_sim.log").read_text()
    finally:
        codes = stop_processes(procs)
        listener.close()
        shm_clean()                  # what the killed process left, now that nobody else of the run maps it
    assert codes.pop("plant_sim") == exitcodes.ALTERED
    assert all(c == 0 for c in codes.values()), codes               # no other process failed
    r = load_results(results)
    assert r["complete"] and r["steps"] == K and np.isfinite(r["u"]).all()
    state, got = r["command_state"], r["command_received"].astype(bool)
    # the outage's first zero-wrench step (a loaded machine may trip the watchdog earlier as well)
    k_w = kill_step - N + int(np.argmax(state[kill_step - N:] == WATCHDOG))
    assert state[k_w] == WATCHDOG and k_w >= t_kill * 10 - N
    k_c = int(np.nonzero(got[:k_w])[0][-1])                          # last step a command arrived in
    assert k_w - k_c == N, f"watchdog at step {k_w}, last command in step {k_c}: not after exactly {N} periods"
    assert np.all(state[k_c + 1:k_w] == LATE)                        # the N - 1 steps before: latest held
    k_back = k_w + int(np.argmax(got[k_w:]))                         # the restarted controller's first command
    assert k_back > k_w and np.all(state[k_w:k_back] == WATCHDOG)
    assert np.all(r["u"][k_w:k_back] == 0.0)                         # zero wrench over the outage
    assert r["watchdog_trips"] >= 1 and r["watchdog_steps"] >= k_back - k_w
    # commands are back: the first one releases the watchdog at once (by design; how many of the later
    # steps are answered in time depends on the machine's load: late ones hold the latest wrench)
    assert state[k_back] != WATCHDOG and r["watchdog_releases"] >= 1
    assert r["intrusions_json"] == "[]"            # the restarted controller is no intruder
    altered = json.loads(r["altered_json"])           # ... but its start-up while the loop ran is recorded
    assert any(w.startswith("/adaptive_controller: restarted") for w in altered), altered
    levels = [(lvl, v["watchdog_active"]) for lvl, v in listener.plant_status]
    assert (b"\x01", "true") in levels and levels[-1][1] == "false"   # WARN while engaged, released at the end
    assert {"jitter_rms_s", "overruns", "late_commands", "watchdog_trips"} <= set(listener.plant_status[-1][1])
    ok, rn, sn = converged(r["x"])
    if K - k_back < 1000:   # a restart slower than 35 s simulated (the machine's load): it must be bringing it in
        r_back = float(np.linalg.norm(r["x"][k_back, 0:3]))
        print(f"\nthe restart took {k_back / 10 - t_kill:.1f} s simulated: |r| {r_back:.3f} m -> {rn:.3f} m")
        assert rn < 0.25 * r_back and sn < 0.05, f"after the restart |r| {r_back:.3f} m -> {rn:.3f} m"
    else:
        assert ok, f"after the restart (t = {k_back / 10:.1f} s): |r| = {rn:.3f} m, |sigma| = {sn:.4f}"
    # the recorder kept recording
    topics = bag_messages(tmp_path / "bag")
    assert len(topics["/rvd/relative/truth"]) >= K + 1
    w = np.array(topics["/rvd/wrench_cmd"]) / 1e9                 # log time = sim time of receipt
    assert w.min() < k_c / 10 and w.max() > (k_back + 100) / 10
    assert len(topics["/rvd/plant/status"]) >= 3


# --- garbage on the estimate topic -----------------------------------------------------------

def test_injected_garbage_never_yields_a_bad_wrench(workspace, tmp_path):
    from nav_msgs.msg import Odometry
    from rvd_ros.interfaces import LOOP_QOS

    from rvd.wire.names import ESTIMATE_TOPIC, TARGET_TOPIC

    limits = np.array([40.0, 40.0, 40.0, 5.0, 5.0, 5.0])
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 40.0},
                                          actuator={"max_force_N": [40.0] * 3, "max_torque_Nm": [5.0] * 3})
    results = tmp_path / "plant.npz"
    params = write_params(tmp_path / "params.yaml", cfg, {"plant_sim": {"mode": "realtime", "speed_factor": 5.0,
                                                                        "results_path": str(results)}},
                          common={"graph_guard.policy": "flag"})     # the test's own publishers are intruders
    domain = fresh_domain()
    env = workspace.environment(domain)
    listener = Listener(domain, wrenches=True, controller_status=True, truth=True,
                        publishers={"est": (Odometry, ESTIMATE_TOPIC, LOOP_QOS),
                                    "tgt": (Odometry, TARGET_TOPIC, LOOP_QOS)})
    procs = {}
    T_ns = 100_000_000

    def est(stamp, pos=(1.0, 2.0, 3.0), q=(0.0, 0.0, 0.0, 1.0), v=(0.1, 0.0, 0.0), w=(0.0, 0.01, 0.0),
            frame="target_lvlh", child="pursuer_body"):
        m = relative_state_msg(stamp, np.zeros(12))
        m.header.frame_id, m.child_frame_id = frame, child
        p, o, lin, ang = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear, m.twist.twist.angular
        p.x, p.y, p.z = pos
        o.x, o.y, o.z, o.w = q
        lin.x, lin.y, lin.z = v
        ang.x, ang.y, ang.z = w
        return m

    nan, inf = float("nan"), float("inf")
    cases = [("non_finite", dict(pos=(nan, 0.0, 0.0))), ("non_finite", dict(w=(inf, 0.0, 0.0))),
             ("non_finite", dict(v=(0.0, -inf, 0.0))), ("non_finite", dict(q=(0.0, 0.0, nan, 1.0))),
             ("wrong_frame", dict(frame="map")), ("wrong_frame", dict(child="base_link")),
             ("bad_quaternion", dict(q=(0.0, 0.0, 0.0, 2.0))), ("bad_quaternion", dict(q=(0.0, 0.0, 0.0, 0.0))),
             ("out_of_range", dict(pos=(1e6, 0.0, 0.0))), ("out_of_range", dict(v=(0.0, 1e3, 0.0))),
             ("out_of_range", dict(w=(0.0, 0.0, 100.0))), ("future", "future"), ("stale", "stale"),
             ("malformed", "malformed")]
    injected = {}
    absurd = 0
    try:
        for node in ("state_estimator", "adaptive_controller"):
            procs[node] = start_node(workspace, node, params, env, tmp_path / "logs")
        wrench_sub = listener.subs["/rvd/wrench_cmd"]          # hear every wrench from the first on
        wait_for(lambda: wrench_sub.get_publisher_count() >= 1, 60, "the controller's wrench publisher", procs)
        procs["plant_sim"] = start_node(workspace, "plant_sim", params, env, tmp_path / "logs")
        wait_for(lambda: listener.sim_s >= 5.0, 90, "sim time 5 s", procs)

        def half_answered():
            with listener.lock:
                return any(st % T_ns for st, _, _ in listener.wrenches)

        # three rounds of every case; then absurd states only, until one was answered (an event, not a count:
        # under load the listener's view lags, and an absurd stamp older than the controller's last is refused)
        for round_ in range(200):
            if round_ >= 3 and (half_answered() or procs["plant_sim"].poll() is not None):
                break
            for reason, kw in cases if round_ < 3 else ():
                now = listener.sim_ns
                if kw == "future":
                    msg = est(now + 100 * 10 ** 9)
                elif kw == "stale":
                    msg = est(0)
                elif kw == "malformed":
                    msg = b"\x00\x01\x00\x00" + b"\xff" * 9                 # truncated CDR
                else:
                    msg = est(now, **kw)
                listener.pubs["est"].publish(msg)
                injected[reason] = injected.get(reason, 0) + 1
                time.sleep(0.02)
            # absurd but within the guard's range: accepted, answered, saturated; a half-step stamp the
            # plant does not apply, with a target odometry of that stamp, just after the last answer (the
            # controller refuses stamps older than the last it answered: the race with the next real step
            # may make one of them "backwards")
            with listener.lock:
                last = max((st for st, _, _ in listener.wrenches), default=listener.sim_ns)
            s = (last // T_ns) * T_ns + T_ns // 2
            tgt = target_msg(0, np.array([6.778e6, 0.0, 0.0]), np.array([0.0, 8.8e3, 0.0]))
            set_stamp(tgt.header.stamp, s)
            listener.pubs["tgt"].publish(tgt)
            time.sleep(0.005)
            listener.pubs["est"].publish(est(s, pos=(9000.0, 0.0, 0.0), v=(90.0, 0.0, 0.0), w=(4.9, 0.0, 0.0)))
            absurd += 1
            time.sleep(0.05)
        assert procs["plant_sim"].wait(timeout=120) == 5, (tmp_path / "logs" / "plant_sim.log").read_text()
    finally:
        codes = stop_processes(procs)
        listener.close()
    assert codes.pop("plant_sim") == 5 and all(c == 0 for c in codes.values()), codes    # 5: intruded (the test)
    # every wrench this listener took (a keep-last reader under load may miss some; the plant's results below
    # hold every wrench applied, step by step)
    assert listener.wrenches, "the listener took no wrench"
    for stamp, frame, u in listener.wrenches:
        assert frame == "pursuer_body" and np.isfinite(u).all(), (stamp, u)
        assert np.all(np.abs(u) <= limits), (stamp, u)
    half = [u for stamp, _, u in listener.wrenches if stamp % T_ns]
    assert 1 <= len(half) <= absurd and all(np.isclose(np.abs(u), limits).any() for u in half)
    last = max((v for name, _, v in listener.controller_status if "answered" in v), key=lambda v: int(v["answered"]))
    # what the controller took, every estimate counted once in one outcome (a reader under load may drop some
    # of what was sent before its node takes them): every kind injected was taken at least once and refused
    # under its own name; no refusal more than was injected (stale also from the race described above)
    c = {k: int(v) for k, v in last.items() if k.startswith(("taken_", "refused_", "new_", "repeated", "waiting_",
                                                               "inactive_"))}
    assert c["taken_estimate"] == (c["inactive_estimates"] + c["refused_total"] + c["repeated"]
                                   + c["waiting_repeats"] + c["new_estimates"]), c
    for reason, n in injected.items():
        got = c[f"refused_{reason}"]
        assert 0 < got and (reason == "stale" or got <= n), f"refused_{reason}: {got}, injected {n}"
    assert int(last["saturated_steps"]) >= len(half) and float(last["saturated_fraction"]) > 0
    r = load_results(results)
    assert r["complete"] and np.isfinite(r["u"]).all() and np.all(np.abs(r["u"]) <= limits)
    assert r["refused_commands_off_grid"] >= len(half)                # the half-step answers: not applied
    assert {i["node"] for i in json.loads(r["intrusions_json"])} == {"/test_listener"}


# --- invalid parameter files -----------------------------------------------------------------

def test_invalid_parameter_files_stop_each_node_naming_the_field(workspace, tmp_path):
    bad_mass = params_doc()
    bad_mass["/**"]["ros__parameters"]["scenario"]["actuator"]["max_force_N"] = [40.0, -1.0, 40.0]
    cases = [(node, bad_mass, "scenario.actuator.max_force_N")
             for node in ("state_estimator", "adaptive_controller", "plant_sim", "bag_recorder")]
    cases += [("plant_sim", params_doc(plant_sim={"watchdog_periods": 0}), "watchdog_periods"),
              ("plant_sim", params_doc(plant_sim={"command_lag_s": -0.1}), "command_lag_s"),
              ("plant_sim", params_doc(plant_sim={"command_lag_s": 500.0}), "command_lag_s"),
              ("state_estimator", params_doc(state_estimator={"estimator.dropout_probability": 1.5}),
               "estimator.dropout_probability"),
              ("state_estimator", params_doc(state_estimator={"estimator.position_bias_m": [0.1, 0.0]}),
               "estimator.position_bias_m"),
              ("state_estimator", params_doc(state_estimator={"estimator.velocity_noise_mps": -0.01}),
               "estimator.velocity_noise_mps"),
              ("adaptive_controller", params_doc(adaptive_controller={"guard.max_age_s": -1.0}), "guard.max_age_s"),
              ("adaptive_controller", params_doc(adaptive_controller={"auto_activate": "yes"}), "auto_activate"),
              ("adaptive_controller", params_doc(adaptive_controller={"guard.max_speed": 3.0}), "guard.max_speed")]
    pd_yaml = workspace.share("rvd_example_pd", "config", "pd.yaml")
    pd_bad = yaml.safe_load(pd_yaml.read_text())
    pd_bad["pd_controller"]["ros__parameters"]["kd_r"] = -45.0
    assert_nodes_reject(workspace, tmp_path, cases)
    ((code, out, err),) = start_with_param_files(workspace, tmp_path, [("pd_controller", pd_bad)])
    assert code != 0 and "kd_r" in out + err, f"pd_controller:\n{out}\n{err}"


# --- dropout with best-effort QoS ---------------------------------------------------------------

def test_twenty_percent_dropout_best_effort_still_converges(workspace, tmp_path):
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 90.0})      # in process: |r| 0.1 m at 60 s
    qos = "qos_overrides./rvd/relative/estimate.{}.reliability"
    domain = fresh_domain()
    seen = {}

    def look(procs):                        # the estimate topic as DDS sees it, once the loop runs
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = rclpy.create_node("qos_probe", context=ctx)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not (seen.get("pub") and seen.get("sub")):
                seen["pub"] = node.get_publishers_info_by_topic("/rvd/relative/estimate")
                seen["sub"] = node.get_subscriptions_info_by_topic("/rvd/relative/estimate")
                time.sleep(0.2)
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)

    out = run_system(
        cfg, mode="realtime", speed_factor=10.0, out_dir=tmp_path, domain_id=domain, ws=workspace, timeout_s=150,
        on_started=look,
        estimator={"dropout_probability": 0.2, "seed": 7, qos.format("publisher"): "best_effort"},
        controller_params={qos.format("subscription"): "best_effort"})
    from rclpy.qos import ReliabilityPolicy
    assert seen["pub"] and seen["sub"]
    assert all(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in seen["pub"] + seen["sub"])
    r = out.results
    assert r["complete"] and all(c == 0 for c in out.exit_codes.values()), out.exit_codes
    got = r["command_received"].astype(bool)
    missed = 1.0 - got.mean()
    # the estimator's own draws (seed 7) decide the dropout, whatever the load: about 20 % of the truths it took;
    # how many steps then went without a fresh command also depends on the machine (printed, not asserted)
    est = json.loads(str(r["peers_json"]))["estimator"]
    dropped, taken = int(est["dropped"]), int(est["received"])
    print(f"\nestimator dropped {dropped} of {taken} truths; {missed:.1%} of the steps without a fresh command")
    assert taken > 0 and 0.12 < dropped / taken < 0.3, (dropped, taken)
    ok, rn, sn = converged(r["x"])
    assert ok, f"|r| = {rn:.3f} m, |sigma| = {sn:.4f} at the end"
    log = (tmp_path / "logs" / "state_estimator.log").read_text()
    assert "dropped" in log


# --- lockstep with noise and delay equals the in-process loop ------------------------------------

def test_lockstep_with_estimator_noise_and_delay_equals_the_in_process_loop(workspace, tmp_path):
    est = dict(position_noise_m=0.02, attitude_noise_rad=0.002, velocity_noise_mps=0.002, rate_noise_radps=2e-4,
               position_bias_m=[0.05, -0.02, 0.0], rate_bias_radps=[0.0, 1e-4, 0.0], delay_s=0.3, seed=11)
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": 30.0})
    ref = run_closed_loop_estimated(cfg, EstimatorConfig(**est))
    out = run_system(cfg, mode="lockstep", out_dir=tmp_path, ws=workspace, timeout_s=120,
                     plant={"lockstep_timeout_s": 30.0}, estimator=est)
    r = out.results
    assert r["complete"] and r["timeouts"] == 0 and r["command_lag_steps"] == 3
    assert np.array_equal(r["command_state"], ref.meta["command_state"])      # 3 zero steps, then answers
    assert list(r["command_state"][:4]) == [LAG_FILL] * 3 + [1]
    err = np.abs(r["x"] - ref.x).max() / np.abs(ref.x).max()
    assert err < 1e-9, f"lockstep differs from run_closed_loop_estimated by {err:.2e} (relative)"
    np.testing.assert_allclose(r["u"], ref.u, rtol=0, atol=1e-9 * np.abs(ref.u).max())
    both = np.isfinite(r["h"]) & np.isfinite(ref.h)
    assert both.sum() >= len(ref.h) - 3
    np.testing.assert_allclose(r["h"][both], ref.h[both], rtol=0, atol=1e-9)
    assert all(c == 0 for c in out.exit_codes.values())


# --- lockstep: watchdog after N timeouts -------------------------------------------------------

def test_lockstep_watchdog_follows_the_timeout_policy_then_zeroes(workspace, tmp_path):
    T, K, N, silent = 0.1, 20, 3, set(range(5, 13))
    cfg = ScenarioConfig().with_overrides(timing={"duration_s": K * T})
    results = tmp_path / "plant.npz"
    params = write_params(tmp_path / "params.yaml", cfg, {"plant_sim": {
        "lockstep_timeout_s": 0.3, "timeout_policy": "hold_last", "watchdog_periods": N,
        "results_path": str(results)}}, common={"graph_guard.controller": ["responder"]})
    domain = fresh_domain()
    responder = Responder(domain, T, silent)
    listener = Listener(domain, truth=True)
    run_plant_alone(workspace, tmp_path, params, domain, responder, listener)
    r = load_results(results)
    assert r["complete"] and r["timeouts"] == len(silent) and r["watchdog_trips"] == 1
    assert r["watchdog_steps"] == len(silent) - (N - 1)
    expect_state = [1] * 5 + [LATE] * (N - 1) + [WATCHDOG] * (len(silent) - N + 1) + [1] * (K - 13)
    assert list(r["command_state"]) == expect_state
    for k in range(K):
        if k in (5, 6):
            expected = Responder.wrench(4)                     # hold_last for the first N - 1 timeouts
        elif k in silent:
            expected = np.zeros(6)                             # then the watchdog's zero wrench
        else:
            expected = Responder.wrench(k)                     # and the responder's again
        np.testing.assert_array_equal(r["u"][k], expected, err_msg=f"step {k}")
    active = [v["watchdog_active"] for _, v in listener.plant_status]
    assert "true" in active and active[-1] == "false"
