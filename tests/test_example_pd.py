"""The example third-party controller ``rvd_example_pd`` against the wire interface and the plant.

What is validated and why:

* the package is written only against the interface: no module of it imports ``rvd`` (a
  third party would not have it), and the law ``pd_law`` needs nothing but NumPy;
* the shipped parameters (``config/pd.yaml``) are the law's defaults and they make the pursuer
  converge on the true plant of the paper's scenario (``rvd.dynamics.plant.Plant``) from the paper's
  initial state: |r| < 0.5 m and |sigma| < 0.05 within 200 s, with the true model and with the
  adaptive controller's wrong estimates (52 kg, diag(3, 6, 3)) in the feedforward. The plant
  state is turned into exactly the numbers the two Odometry messages carry (position in
  target_lvlh, quaternion [x, y, z, w], v and omega in pursuer_body; target ECI position and
  [r_dot, r_t nu_dot, 0], [0, 0, nu_dot]);
* the feedforward is right, not merely harmless: with gains near zero and m_hat, J_hat true,
  the plant's relative acceleration seen from target_lvlh and its angular acceleration vanish
  (finite differences of the plant's own propagation are the truth);
* the node's message handling gives the same wrench as the law on numbers, and the running
  node answers with the estimate's stamp and holds on a non-finite estimate (over DDS, ``ros``).
"""
import ast
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rvd_example_pd.pd_law import PDParams, TargetRates, pd_wrench

from rvd.dynamics.attitude import dcm_to_mrp, mrp_to_dcm, mrp_to_quat
from rvd.dynamics.orbit import lvlh_dcm
from rvd.dynamics.plant import Plant, rk4_propagate
from rvd.dynamics.relative import relative_derivative
from rvd.params.scenario import ScenarioConfig

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros2_ws" / "src" / "rvd_example_pd"

T = 0.1        # control period [s]
DURATION = 200.0


def shipped_params(**override) -> PDParams:
    p = yaml.safe_load((PKG / "config" / "pd.yaml").read_text())["pd_controller"]["ros__parameters"]
    p = {k: v for k, v in p.items() if k != "use_sim_time"}
    p.update(override)
    return PDParams(**p)


# --- the wire: what the messages would carry -----------------------------------------------

def estimate_fields(x):
    """/rvd/relative/estimate of plant state x: position_tb, quat_xyzw, v_pb, omega_pb."""
    r_pb, sigma, v, omega = x[0:3], x[3:6], x[6:9], x[9:12]
    R = mrp_to_dcm(sigma)                      # tb components -> pb components
    return R.T @ r_pb, mrp_to_quat(sigma), v.copy(), omega.copy()


def target_fields(plant):
    """/rvd/target/odom: ECI position, lvlh quaternion, twist.linear, twist.angular."""
    r, v = plant.target_eci()
    r_t = float(np.linalg.norm(r))
    h = np.cross(r, v)
    nu_dot = float(np.linalg.norm(h)) / r_t ** 2
    q = mrp_to_quat(dcm_to_mrp(lvlh_dcm(r, v)))
    return r, q, np.array([r @ v / r_t, r_t * nu_dot, 0.0]), np.array([0.0, 0.0, nu_dot])


def target_rates(plant) -> TargetRates:
    pos, _, lin, ang = target_fields(plant)
    return TargetRates.from_odometry(pos, lin, ang)


def _fmt(ts):
    return "never" if ts is None else f"{ts:.1f} s"


def settle_time(t, a, threshold):
    """First time after which a stays below threshold to the end (None if it never does)."""
    above = np.nonzero(a >= threshold)[0]
    if len(above) == 0:
        return float(t[0])
    return None if above[-1] == len(a) - 1 else float(t[above[-1] + 1])


def closed_loop(params: PDParams, cfg=None, duration=DURATION):
    plant = Plant(cfg or ScenarioConfig())
    K = int(round(duration / T))
    t = np.arange(K + 1) * T
    x = np.empty((K + 1, 12))
    u = np.empty((K, 6))
    for k in range(K):
        x[k] = plant.x
        u[k] = pd_wrench(*estimate_fields(plant.x), target_rates(plant), params)
        plant.step(u[k], T)
    x[K] = plant.x
    return t, x, u


# --- (a) the package speaks only the interface ----------------------------------------------

def _imports(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def test_its_copy_of_the_wire_names_is_the_interface():
    """The package keeps its own topic names (it depends on no rvd code): they must be rvd.wire's."""
    from rvd_example_pd import pd_controller_node as node

    from rvd.wire import names as wire
    assert (node.ESTIMATE_TOPIC, node.TARGET_TOPIC, node.WRENCH_TOPIC, node.BODY_FRAME) == \
        (wire.ESTIMATE_TOPIC, wire.TARGET_TOPIC, wire.WRENCH_TOPIC, wire.BODY_FRAME)


def test_package_imports_nothing_from_rvd():
    sources = sorted(PKG.rglob("*.py"))
    assert PKG / "rvd_example_pd" / "pd_law.py" in sources and PKG / "setup.py" in sources
    for path in sources:
        mods = list(_imports(path))
        assert not [m for m in mods if m == "rvd" or m.startswith("rvd.")], path
        text = path.read_text()
        assert not re.search(r"""(import_module|__import__)\(\s*['"]rvd['".]""", text), path
        assert "src/rvd" not in text and "sys.path" not in text, path


def test_pd_law_needs_only_numpy():
    mods = {m.split(".")[0] for m in _imports(PKG / "rvd_example_pd" / "pd_law.py")}
    assert mods <= {"__future__", "math", "dataclasses", "numpy"}, mods


def test_shipped_parameters_are_the_law_defaults():
    assert shipped_params() == PDParams()


# --- (b) offline closed loop on the true plant ----------------------------------------------

MODELS = {
    "true model": {},
    "estimated model 52 kg, diag(3,6,3)": dict(mass_hat_kg=52.0, inertia_hat_kgm2=[3.0, 6.0, 3.0]),
}


@pytest.mark.parametrize("model", list(MODELS))
def test_offline_closed_loop_converges(model):
    params = shipped_params(**MODELS[model])
    t, x, u = closed_loop(params)
    rn = np.linalg.norm(x[:, 0:3], axis=1)
    sn = np.linalg.norm(x[:, 3:6], axis=1)
    ts_r, ts_s = settle_time(t, rn, 0.5), settle_time(t, sn, 0.05)
    ts_r01 = settle_time(t, rn, 0.1)
    tail = t >= t[-1] - 20.0
    fn, tn = np.linalg.norm(u[:, 0:3], axis=1), np.linalg.norm(u[:, 3:6], axis=1)
    print(f"\n[rvd_example_pd, {model}] kp_r={params.kp_r} kd_r={params.kd_r} kp_sigma={params.kp_sigma} "
          f"kd_omega={params.kd_omega}: |r|<0.5 m after {_fmt(ts_r)}, |r|<0.1 m after {_fmt(ts_r01)}, "
          f"|sigma|<0.05 after {_fmt(ts_s)}; final (last 20 s) |r| {rn[tail].mean():.3e} m, "
          f"|sigma| {sn[tail].mean():.3e}; peak |f| {fn.max():.1f} N, peak |tau| {tn.max():.2f} N m, "
          f"int |f| dt {fn.sum() * T:.0f} N s")
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(u))
    assert ts_r is not None and ts_r <= DURATION and ts_s is not None and ts_s <= DURATION
    assert rn[-1] < 0.5 and sn[-1] < 0.05
    assert fn.max() <= params.max_force_N + 1e-9 and tn.max() <= params.max_torque_Nm + 1e-9


def test_wire_quantities_reproduce_the_plant_frames():
    """The numbers built above carry what the interface says (checked against the plant's own terms)."""
    plant = Plant(ScenarioConfig())
    plant.step(np.zeros(6), 50 * T)
    pos_tb, q, _, _ = estimate_fields(plant.x)
    s = q[0:3] / (1.0 + q[3])
    assert np.allclose(s, plant.x[3:6], atol=1e-14)
    assert np.allclose(mrp_to_dcm(s) @ pos_tb, plant.x[0:3], atol=1e-12)
    tgt = target_rates(plant)
    _, nu_dot, nu_ddot, r_t = plant.orbit.kinematics(plant.t)
    assert np.isclose(tgt.r_t, r_t, rtol=1e-13) and np.isclose(tgt.nu_dot, nu_dot, rtol=1e-11)
    assert np.isclose(tgt.nu_ddot, nu_ddot, rtol=1e-8, atol=1e-18)


def test_feedforward_cancels_the_plant_terms():
    """Gains ~0 and a true model: what is left of the plant's relative dynamics is ~0.

    x: 200 m away, 0.5 m/s, tumbling at 0.2 rad/s, near perigee where nu_ddot != 0 (t = 300 s).
    Uncompensated, the relative acceleration seen from target_lvlh is ~1e-3 m/s^2 (Coriolis,
    gravity gradient) and J omega_dot ~1e-2 N m (gyroscopic); both must vanish.
    """
    cfg = ScenarioConfig()
    cfg.disturbance.force_amplitude_N = [0.0, 0.0, 0.0]
    cfg.disturbance.torque_amplitude_Nm = [0.0, 0.0, 0.0]
    plant = Plant(cfg)
    plant.step(np.zeros(6), 3000 * T)
    plant.x = np.array([200.0, 100.0, -100.0, -0.3, -0.4, 0.2, 0.5, -0.5, 0.1, 0.2, -0.1, 0.15])
    eps = dict(kp_r=1e-12, kd_r=1e-12, kp_sigma=1e-12, kd_omega=1e-12, max_force_N=0.0, max_torque_Nm=0.0)
    m, J = cfg.spacecraft.mass_kg, cfg.spacecraft.inertia_matrix()
    tgt = target_rates(plant)

    def residuals(params):
        u = pd_wrench(*estimate_fields(plant.x), tgt, params)
        args = (plant._m, plant._J, plant._J_inv, plant._orb, plant._dist_n, plant._dist_amp)
        h = 0.05

        def rho(x):  # relative position in target_lvlh components
            return mrp_to_dcm(x[3:6]).T @ x[0:3]
        xp = rk4_propagate(plant.x, plant.t, u, h / 50, 50, *args)
        xm = rk4_propagate(plant.x, plant.t, u, -h / 50, 50, *args)
        acc = (rho(xp) - 2.0 * rho(plant.x) + rho(xm)) / h ** 2
        _, nd, ndd, r_t = plant.orbit.kinematics(plant.t)
        xdot = relative_derivative(plant.x, u, np.zeros(6), plant._m, plant._J, plant._J_inv, r_t, nd, ndd,
                                   plant.orbit.mu)
        return float(np.linalg.norm(acc)), float(np.linalg.norm(J @ xdot[9:12]))

    acc_ff, tq_ff = residuals(shipped_params(mass_hat_kg=m, inertia_hat_kgm2=list(np.diag(J)), **eps))
    acc_0, tq_0 = residuals(shipped_params(orbital_feedforward=False, gyroscopic_feedforward=False, **eps))
    assert acc_0 > 1e-4 and tq_0 > 1e-3                     # the terms are there to cancel
    assert acc_ff < 1e-3 * acc_0 and tq_ff < 1e-9 * tq_0 + 1e-12


# --- the node's message path (no DDS) and the running node (DDS) -------------------------

def _odometry(stamp_ns, frame, child, pos, quat, lin, ang):
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    msg.header.frame_id, msg.child_frame_id = frame, child
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(a) for a in pos)
    q.x, q.y, q.z, q.w = (float(a) for a in quat)
    tl, ta = msg.twist.twist.linear, msg.twist.twist.angular
    tl.x, tl.y, tl.z = (float(a) for a in lin)
    ta.x, ta.y, ta.z = (float(a) for a in ang)
    return msg


def test_node_message_path_matches_the_law():
    pytest.importorskip("nav_msgs.msg")
    from rvd_example_pd.pd_controller_node import target_from_msg, wrench_from_estimate, wrench_msg
    plant = Plant(ScenarioConfig())
    params = shipped_params()
    for _ in range(5):
        est = _odometry(int(plant.t * 1e9), "target_lvlh", "pursuer_body", *estimate_fields(plant.x))
        tgt = _odometry(int(plant.t * 1e9), "eci", "target_lvlh", *target_fields(plant))
        u = wrench_from_estimate(est, target_from_msg(tgt), params)
        assert np.array_equal(u, pd_wrench(*estimate_fields(plant.x), target_rates(plant), params))
        out = wrench_msg(est.header.stamp, u)
        assert out.header.stamp == est.header.stamp and out.header.frame_id == "pursuer_body"
        plant.step(u, 100 * T)


@pytest.mark.ros
def test_running_node_follows_the_rules_of_the_interface_page():
    """The PD node over DDS, written only against docs/interfaces.md: it answers with the estimate's
    stamp and the target of that stamp, also when the target arrives second (an earlier target of
    another orbit position must not be used); it refuses an estimate with a NaN, with other frames,
    and a target with other frames; hostile bytes never stop it."""
    rclpy = pytest.importorskip("rclpy")
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    assert os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST" and os.environ.get("ROS_DOMAIN_ID")
    ctx_domain = int(os.environ["ROS_DOMAIN_ID"])
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "rvd_example_pd.pd_controller_node", "--ros-args",
                             "--params-file", str(PKG / "config" / "pd.yaml")],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ctx_domain)
    node = executor = None
    try:
        node = rclpy.create_node("test_pd_client", context=ctx)
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10,
                         durability=DurabilityPolicy.VOLATILE)
        pub_est = node.create_publisher(Odometry, "/rvd/relative/estimate", qos)
        pub_tgt = node.create_publisher(Odometry, "/rvd/target/odom", qos)
        got = {}
        node.create_subscription(WrenchStamped, "/rvd/wrench_cmd",
                                 lambda m: got.setdefault((m.header.stamp.sec, m.header.stamp.nanosec), m), qos)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 20.0
        while (pub_est.get_subscription_count() < 1 or pub_tgt.get_subscription_count() < 1
               or node.count_publishers("/rvd/wrench_cmd") < 1):
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "pd_controller did not match within 20 s"
            executor.spin_once(timeout_sec=0.05)

        plant = Plant(ScenarioConfig())
        params = shipped_params()

        def answer(stamp_ns, est):
            key = divmod(stamp_ns, 10 ** 9)
            pub_est.publish(est)
            t_end = time.monotonic() + 0.5
            while key not in got and time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.02)
            return got.get(key)

        def as_array(m):
            w = m.wrench
            return np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])

        # Warm-up until both subscriptions of the node demonstrably work (discovery is not
        # symmetric: our writer may match before the node's reader does, and volatile samples
        # sent before that are lost). Stamps 1 ns, 2 ns, ... carry the state of t = 0.
        expected0 = pd_wrench(*estimate_fields(plant.x), target_rates(plant), params)
        for n in range(1, 41):
            pub_tgt.publish(_odometry(n, "eci", "target_lvlh", *target_fields(plant)))
            m = answer(n, _odometry(n, "target_lvlh", "pursuer_body", *estimate_fields(plant.x)))
            if m is not None and np.allclose(as_array(m), expected0, rtol=1e-9, atol=1e-9):
                break
        else:
            pytest.fail("pd_controller never answered with the target's terms")

        def target_with(stamp_ns, p):
            return _odometry(stamp_ns, "eci", "target_lvlh", *target_fields(p))

        u_prev = None
        for k in range(4):
            stamp_ns = 10 ** 9 * 7 + 100_000_000 * k           # 7.0 s, 7.1 s, ...
            fields = list(estimate_fields(plant.x))
            if k == 2:
                fields[0] = np.array([np.nan, 0.0, 0.0])
            est = _odometry(stamp_ns, "target_lvlh", "pursuer_body", *fields)
            pub_tgt.publish(_odometry(stamp_ns, "eci", "target_lvlh", *target_fields(plant)))
            t_end = time.monotonic() + 0.05                    # the target odometry lands first
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.01)
            m = answer(stamp_ns, est)
            if k == 2:                                          # a NaN: refused, not answered
                assert m is None, "an estimate with a NaN was answered"
                plant.step(u_prev, T)
                continue
            assert m is not None, f"no wrench for stamp {stamp_ns} ns"
            u = as_array(m)
            assert m.header.frame_id == "pursuer_body" and np.all(np.isfinite(u))
            assert np.allclose(u, pd_wrench(*estimate_fields(plant.x), target_rates(plant), params),
                               rtol=1e-9, atol=1e-9)
            u_prev = u
            plant.step(u, T)
        # the target arrives second: the estimate waits for it, and is answered with that target's terms,
        # not with the latest earlier one (that of 7.3 s, here a quarter orbit away)
        stamp_ns = 10 ** 9 * 7 + 100_000_000 * 5
        late = Plant(ScenarioConfig().with_overrides(orbit={"true_anomaly0_rad": 1.5}))
        est = _odometry(stamp_ns, "target_lvlh", "pursuer_body", *estimate_fields(plant.x))
        assert answer(stamp_ns, est) is None, "answered before the target of its stamp arrived"
        pub_tgt.publish(target_with(stamp_ns, late))
        t_end = time.monotonic() + 5.0
        key = divmod(stamp_ns, 10 ** 9)
        while key not in got and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.02)
        assert key in got, "the waiting estimate was not answered when its target arrived"
        want = pd_wrench(*estimate_fields(plant.x), target_rates(late), params)
        assert np.allclose(as_array(got[key]), want, rtol=1e-9, atol=1e-9)
        # other frames: an estimate in "map" is refused; a target in "map" is not used (the estimate waits)
        stamp_ns += 100_000_000
        pub_tgt.publish(target_with(stamp_ns, plant))
        assert answer(stamp_ns, _odometry(stamp_ns, "map", "base_link", *estimate_fields(plant.x))) is None
        stamp_ns += 100_000_000
        wrong = target_with(stamp_ns, plant)
        wrong.header.frame_id = "map"
        pub_tgt.publish(wrong)
        assert answer(stamp_ns, _odometry(stamp_ns, "target_lvlh", "pursuer_body", *estimate_fields(plant.x))) is None
        # hostile bytes on both inputs: refused, and the node still answers
        for junk in (b"\x00\x01\x00\x00" + b"\xff" * 9, b"12345678", bytes(range(256)) * 40):
            pub_est.publish(junk)
            pub_tgt.publish(junk)
        stamp_ns = 10 ** 9 * 8
        pub_tgt.publish(_odometry(stamp_ns, "eci", "target_lvlh", *target_fields(plant)))
        m = answer(stamp_ns, _odometry(stamp_ns, "target_lvlh", "pursuer_body", *estimate_fields(plant.x)))
        assert m is not None and proc.poll() is None, "pd_controller stopped answering after hostile bytes"
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
