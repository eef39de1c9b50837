"""What the tests with real rclpy processes share: the built workspace, leased domains, in-test participants.

Every test that starts DDS participants leases a ROS_DOMAIN_ID of its own (rvd.system.domain:
a lock file per domain and no bound DDS port of it on this host), so parallel or leftover
processes never cross-talk, and stops every process it starts (also on failure).
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from rvd.params.nodes import params_file_text, process_sim_time
from rvd.system import domain as domains
from rvd.system import launcher
from rvd.system.description import PD_NODE, PD_PACKAGE, RunDescription
from rvd.wire.codec import RelativeStateEncoder, TargetEncoder, WrenchEncoder, decode_relative_state
from rvd.wire.names import NS_PER_S

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
FASTDDS = Path(sys.executable).with_name("fastdds")
LOOP_NODES = ("state_estimator", "adaptive_controller", "plant_sim")
_LEASES: list = []


def fresh_domain() -> int:
    """A ROS_DOMAIN_ID of this test alone, held until the test session ends (give it to run_system)."""
    lease = domains.lease()
    _LEASES.append(lease)
    return lease.domain_id


def _held(domain_id):
    """The lease of a domain from :func:`fresh_domain` (None: let the launcher lease one)."""
    if domain_id is None:
        return None
    return next(le for le in _LEASES if le.domain_id == domain_id)


def quiet(_):
    pass


def cli_env(**extra) -> dict:
    """The environment for a launcher started as a command: without the session's ROS_DOMAIN_ID (an exported
    id is a user's explicit choice; the launcher leases a free one itself)."""
    import os
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env.update(extra)
    return env


def node_command(ws, node: str, params: Path, args=(), extra=()) -> list[str]:
    """The command line ``ros2 run`` would run for one executable of the workspace."""
    package = PD_PACKAGE if node == PD_NODE else "rvd_ros"
    return launcher.command(ws, package, node, params, extra=extra, args=args,
                            sim_time=process_sim_time(node, tuple(args)))


def start_node(ws, node, params, env, log_dir, log_name=None, args=(), extra=()) -> subprocess.Popen:
    return launcher.start_process(node_command(ws, node, params, args, extra), env,
                                  Path(log_dir) / f"{log_name or node}.log")


def run_system(cfg, *, ws, out_dir, domain_id=None, timeout_s=180, log=quiet, on_started=None, pd_params_file=None,
               **choices):
    """One run through the launcher: ``choices`` are the fields of :class:`RunDescription` (record off by default).

    ``domain_id``: one of :func:`fresh_domain` (the test's participants may be on it already), or None.
    """
    choices.setdefault("record", False)
    desc = RunDescription(cfg, **choices)
    return launcher.run(desc, out_dir=out_dir, domain_id=_held(domain_id), ws=ws, timeout_s=timeout_s, log=log,
                        on_started=on_started, pd_params_file=pd_params_file, echo=False)


def write_params(path: Path, cfg=None, nodes=None, common=None) -> Path:
    path.write_text(params_file_text(cfg, nodes, common))
    return path


def shm_clean():
    """After a SIGKILL: remove the Fast DDS shared-memory files nobody holds any more."""
    subprocess.run([str(FASTDDS), "shm", "clean"], capture_output=True, timeout=30)


def converged(x) -> tuple[bool, float, float]:
    """The example PD's offline criteria: final |r| < 0.5 m and |sigma| < 0.05."""
    r, s = float(np.linalg.norm(x[-1, 0:3])), float(np.linalg.norm(x[-1, 3:6]))
    return r < 0.5 and s < 0.05, r, s


def wait_for(cond, timeout, what, procs=None, step=0.05):
    deadline = time.monotonic() + timeout
    while not cond():
        if procs:
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f"while waiting for {what}: exited {dead}"
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(step)


def bag_messages(bag_dir: Path) -> dict:
    """{topic: [log_time ns, ...]} of the bag's .mcap (an independent reader: the mcap package)."""
    from mcap.reader import make_reader
    out = {}
    for f in sorted(Path(bag_dir).glob("*.mcap")):
        with open(f, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages():
                out.setdefault(channel.topic, []).append(message.log_time)
    return out


def stamp_ns(stamp) -> int:
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def set_stamp(stamp, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


def relative_state_msg(stamp: int, x):
    """A nav_msgs/Odometry object of the relative state (through the nodes' own codec and rclpy)."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    return deserialize_message(RelativeStateEncoder().encode(stamp, x), Odometry)


def target_msg(stamp: int, r_eci, v_eci):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message
    return deserialize_message(TargetEncoder().encode(stamp, r_eci, v_eci), Odometry)


def wrench_msg(stamp: int, u):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    return deserialize_message(WrenchEncoder().encode(stamp, u), WrenchStamped)


def relative_state_from_msg(msg):
    from rclpy.serialization import serialize_message
    return decode_relative_state(serialize_message(msg))


# --- participants in the test process ---------------------------------------------------------

def _values(msg) -> dict:
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}


class Participant:
    """An rclpy node in this process (own context, own thread)."""

    def __init__(self, domain: int, name: str):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.lock = threading.Lock()
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = None

    def start(self):
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        return self

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        """Stop the spinning thread, then the executor, then the node (destroying a node an executor
        still spins in another thread crashed a test process once: a segmentation fault in destroy_node)."""
        import rclpy
        self._stop.set()
        if self.thread is not None:
            self.thread.join(timeout=60)
            if self.thread.is_alive():        # stuck in a callback: leave the node to the process's end
                rclpy.try_shutdown(context=self.ctx)
                return
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


class Listener(Participant):
    """Records /clock, the statuses and the wrenches, and offers publishers and service clients to the test."""

    def __init__(self, domain: int, wrenches=False, controller_status=False, truth=False, publishers=(),
                 clients=(), name="test_listener"):
        super().__init__(domain, name)
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from rvd_ros.interfaces import LOOP_QOS

        from rvd.wire.names import (
            ESTIMATOR_STATUS_TOPIC,
            PLANT_STATUS_TOPIC,
            RECORDER_STATUS_TOPIC,
            STATUS_TOPIC,
            TRUTH_TOPIC,
            WRENCH_TOPIC,
        )

        self.sim_ns = 0
        self.plant_status, self.controller_status, self.wrenches = [], [], []
        self.estimator_status, self.recorder_status = [], []
        node = self.node
        node.create_subscription(Clock, "/clock", self._on_clock, 10)
        node.create_subscription(DiagnosticArray, PLANT_STATUS_TOPIC, self._keep(self.plant_status), LOOP_QOS)
        node.create_subscription(DiagnosticArray, ESTIMATOR_STATUS_TOPIC, self._keep(self.estimator_status), LOOP_QOS)
        node.create_subscription(DiagnosticArray, RECORDER_STATUS_TOPIC, self._keep(self.recorder_status), LOOP_QOS)
        if controller_status:
            node.create_subscription(DiagnosticArray, STATUS_TOPIC, self._on_controller_status, LOOP_QOS)
        self.subs = {}
        if wrenches:
            self.subs[WRENCH_TOPIC] = node.create_subscription(WrenchStamped, WRENCH_TOPIC, self._on_wrench,
                                                               LOOP_QOS)
        if truth:      # the plant then waits for this participant too: it hears the plant from step 0 on
            node.create_subscription(Odometry, TRUTH_TOPIC, lambda m: None, LOOP_QOS, raw=True)
        self.pubs = {name: node.create_publisher(t, topic, qos) for name, (t, topic, qos) in dict(publishers).items()}
        self.clients = {name: node.create_client(t, srv) for name, (t, srv) in dict(clients).items()}
        self.start()

    def _on_clock(self, m):
        self.sim_ns = stamp_ns(m.clock)

    def _keep(self, store):
        def keep(m):
            with self.lock:
                store.append((m.status[0].level, _values(m)))
        return keep

    def _on_controller_status(self, m):
        with self.lock:
            self.controller_status.append((m.status[0].name, stamp_ns(m.header.stamp), _values(m)))

    def _on_wrench(self, m):
        w = m.wrench
        with self.lock:
            self.wrenches.append((stamp_ns(m.header.stamp), m.header.frame_id,
                                  np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])))

    @property
    def sim_s(self) -> float:
        return self.sim_ns / 1e9

    def call(self, name, request, timeout=20.0):
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=timeout), f"service of {name} not available"
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, f"{name}: no response within {timeout} s"
            time.sleep(0.01)
        return future.result()


class Responder(Participant):
    """A stand-in controller: answers /rvd/relative/truth with u(k), except at the steps in ``skip``."""

    def __init__(self, domain: int, T: float, skip: set, name="responder"):
        super().__init__(domain, name)
        from geometry_msgs.msg import WrenchStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from rvd_ros.interfaces import LOOP_QOS

        from rvd.wire.names import CLOCK_TOPIC, TARGET_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC

        self.T_ns, self.skip = int(round(T * 1e9)), skip
        self.truth, self.target_stamps, self.clock_stamps = {}, [], []
        self.pub = self.node.create_publisher(WrenchStamped, WRENCH_TOPIC, LOOP_QOS)
        self.node.create_subscription(Odometry, TRUTH_TOPIC, self._on_truth, LOOP_QOS)
        self.node.create_subscription(Odometry, TARGET_TOPIC,
                                      lambda m: self.target_stamps.append(stamp_ns(m.header.stamp)), LOOP_QOS)
        self.node.create_subscription(Clock, CLOCK_TOPIC, lambda m: self.clock_stamps.append(stamp_ns(m.clock)), 10)
        self.start()

    @staticmethod
    def wrench(k: int) -> np.ndarray:
        return np.array([1.0 + k, -0.5 * k, 0.25, 0.01 * k, -0.02, 0.003 * k])

    def _on_truth(self, msg):
        stamp, x = relative_state_from_msg(msg)
        k, rem = divmod(stamp, self.T_ns)
        assert rem == 0
        self.truth[k] = x
        if k not in self.skip:
            self.pub.publish(wrench_msg(stamp, self.wrench(k)))


def run_plant_alone(workspace, tmp_path, params, domain, *helpers, expect=0):
    """Run plant_sim to its end against in-test stand-ins (closed afterwards); its exit code must be ``expect``."""
    procs = {}
    try:
        procs["plant_sim"] = start_node(workspace, "plant_sim", params, workspace.environment(domain),
                                        tmp_path / "logs")
        assert procs["plant_sim"].wait(timeout=90) == expect, (tmp_path / "logs" / "plant_sim.log").read_text()
    finally:
        launcher.stop_processes(procs)
        for h in helpers:
            h.close()


# --- parameter files -----------------------------------------------------------------------------

def params_doc(**node_sections):
    """The shipped parameter document with node sections changed (dotted names nested)."""
    doc = yaml.safe_load(params_file_text())
    for node, values in node_sections.items():
        sec = doc.setdefault(node, {"ros__parameters": {}})["ros__parameters"]
        for name, v in values.items():
            cur = sec
            *head, last = name.split(".")
            for part in head:
                cur = cur.setdefault(part, {})
            cur[last] = v
    return doc


def start_with_param_files(workspace, tmp_path, cases, timeout_s=90):
    """Start each (node, params document) as its own process; return [(returncode, stdout, stderr)]."""
    env = workspace.environment(fresh_domain())
    procs, outputs = {}, {}
    try:
        for i, (node, doc) in enumerate(cases):
            f = tmp_path / f"bad{i}.yaml"
            f.write_text(yaml.safe_dump(doc, sort_keys=False))
            procs[i] = subprocess.Popen(node_command(workspace, node, f), env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        outputs = {i: p.communicate(timeout=timeout_s) for i, p in procs.items()}
    finally:
        launcher.stop_processes({str(i): p for i, p in procs.items()})
    return [(procs[i].returncode, *outputs[i]) for i in range(len(cases))]


def assert_nodes_reject(workspace, tmp_path, cases):
    """Every (node, params document, field) case exits 2 with a message naming the field."""
    results = start_with_param_files(workspace, tmp_path, [(n, d) for n, d, _ in cases])
    for (node, _, field), (code, out, err) in zip(cases, results):
        assert code == 2, f"{node}: exit {code}\n{out}\n{err}"
        assert f"invalid parameter: {field}:" in err, f"{node} should name {field}:\n{err}"


# --- message objects of an independent reader (rosbags, mcap_ros2, rclpy) -> the loop's numbers ------

def _xyz(v) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def odometry_to_state(msg) -> np.ndarray:
    """x = [r, sigma, v, omega] (12,) of a relative Odometry object (any reader's, by field names)."""
    from rvd.wire.fields import relative_state_from_fields
    pose, twist = msg.pose.pose, msg.twist.twist
    o = pose.orientation
    return relative_state_from_fields(_xyz(pose.position), [float(o.x), float(o.y), float(o.z), float(o.w)],
                                      _xyz(twist.linear), _xyz(twist.angular))


def odometry_to_target(msg, mu: float):
    """The TargetState of a ``/rvd/target/odom`` Odometry object."""
    from rvd.wire.fields import target_from_fields
    tw = msg.twist.twist
    return target_from_fields(_xyz(msg.pose.pose.position), _xyz(tw.linear), _xyz(tw.angular), float(mu))


def wrench_to_array(msg) -> np.ndarray:
    """u = [force, torque] (6,) of a WrenchStamped (or Wrench) object."""
    w = msg.wrench if hasattr(msg, "wrench") else msg
    return np.array(_xyz(w.force) + _xyz(w.torque))
