"""The loop's codec (rvd.wire.cdr, rvd.wire.codec) against rclpy's serializer, hostile bytes, and the shipped
parameter file.

No DDS, no processes. What is validated and why:

* the CDR bytes the nodes publish are exactly rclpy's serialization of the same message (checked
  by deserializing both ways: padding bytes may differ), built independently here from message
  objects; the decoders read rclpy-serialized messages back to the same numbers, including other
  frame-id lengths and big-endian data; an XCDR2 encapsulation is refused by name;
* the relative state survives the wire: position in target_lvlh = R^T r, quaternion of
  mrp_to_quat, velocities in pursuer_body; round trip to 1e-13, and against an independent
  quaternion rotation (not mrp_to_dcm) for the frame of the position;
* the target message gives the controller the very TargetState of the in-process loop
  (``TargetState.from_eci``), bit for bit, and its quaternion rotates eci axes onto LVLH axes;
* hostile bytes: every truncation of every message, every single-byte flip, random byte strings
  and oversized messages (property-based, hypothesis) are either decoded or refused with
  ``WireError`` and a reason — never any other exception;
* the private rclpy adapter still works with this rclpy (fails loudly when a new one changes it);
* the shipped config/scenario.yaml is the dataclass defaults plus the nodes' defaults (one source
  of truth), and loads with rvd.params.scenario to ScenarioConfig().
"""
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from hypothesis import given
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock

from rvd.dynamics.orbit import KeplerOrbit, TargetState, lvlh_dcm
from rvd.params.nodes import COMMON_PARAMETERS, NODE_PARAMETERS, SHIPPED_HEADER, params_file_text, runs_on_sim_time
from rvd.params.scenario import ScenarioConfig, load_scenario
from rvd.wire import cdr, codec
from rvd.wire.fields import relative_state_fields, relative_state_from_fields
from rvd.wire.names import ns_to_seconds, seconds_to_ns

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros2_ws" / "src" / "rvd_ros"
RNG = np.random.default_rng(7)


def random_state():
    sigma = RNG.normal(size=3)
    sigma *= RNG.uniform(0.05, 1.0) / np.linalg.norm(sigma)
    return np.concatenate([RNG.normal(scale=20, size=3), sigma, RNG.normal(size=3), RNG.normal(scale=0.1, size=3)])


def quat_rotate(q, v):
    """Active rotation of v by the unit quaternion q = [x, y, z, w] (Hamilton), independent of rvd."""
    qv, w = np.asarray(q[:3]), q[3]
    return v + 2.0 * np.cross(qv, np.cross(qv, v) + w * v)


def set_stamp(stamp, ns):
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


def odometry_msg(stamp, frame, child, pos, q, lin, ang) -> Odometry:
    """An Odometry built field by field (the reference the codec is checked against)."""
    m = Odometry()
    set_stamp(m.header.stamp, stamp)
    m.header.frame_id, m.child_frame_id = frame, child
    p, o = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z = (float(a) for a in pos)
    o.x, o.y, o.z, o.w = (float(a) for a in q)
    tl, ta = m.twist.twist.linear, m.twist.twist.angular
    tl.x, tl.y, tl.z = (float(a) for a in lin)
    ta.x, ta.y, ta.z = (float(a) for a in ang)
    return m


def wrench_msg(stamp, u) -> WrenchStamped:
    m = WrenchStamped()
    set_stamp(m.header.stamp, stamp)
    m.header.frame_id = "pursuer_body"
    f, t = m.wrench.force, m.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = (float(a) for a in u)
    return m


@pytest.mark.parametrize("stamp_ns", [0, 100_000_000, 123 * 1_000_000_000 + 456_789, 2**31 * 10**9 - 1])
def test_stamps_round_trip(stamp_ns):
    data = codec.WrenchEncoder().encode(stamp_ns, np.zeros(6))
    msg = deserialize_message(data, WrenchStamped)
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp_ns
    assert codec.decode_wrench_command(data)[0] == stamp_ns
    if stamp_ns < 2**53:   # seconds as a float hold every nanosecond up to 2^53 ns (104 days)
        assert seconds_to_ns(ns_to_seconds(stamp_ns)) == stamp_ns


def test_relative_state_encoder_is_rclpy_serialization():
    x = random_state()
    data = codec.RelativeStateEncoder().encode(1_500_000_000, x)
    ref = odometry_msg(1_500_000_000, "target_lvlh", "pursuer_body", *relative_state_fields(x))
    assert deserialize_message(data, Odometry) == ref
    assert len(data) == len(serialize_message(ref))
    stamp, x_back = codec.decode_relative_state(serialize_message(ref))
    assert stamp == 1_500_000_000
    np.testing.assert_allclose(x_back, x, rtol=0, atol=1e-13)


def test_relative_state_frames_and_signs():
    """position = R^T r in target_lvlh: rotating it by the quaternion (tb -> pb axes) gives back r in pb."""
    for _ in range(20):
        x = random_state()
        pos, q, v, w = relative_state_fields(x)
        assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0
        # the quaternion maps tb axes onto pb axes: pb components of a tb vector = q^* v q
        r_pb = quat_rotate(np.array([-q[0], -q[1], -q[2], q[3]]), pos)
        np.testing.assert_allclose(r_pb, x[0:3], atol=1e-12)
        np.testing.assert_array_equal(v, x[6:9])
        np.testing.assert_array_equal(w, x[9:12])
        np.testing.assert_allclose(relative_state_from_fields(pos, q, v, w), x, atol=1e-13)


def test_target_message_gives_the_in_process_target_state():
    cfg = ScenarioConfig().with_overrides(orbit={"inclination_rad": 0.7, "raan_rad": 1.1, "arg_perigee_rad": 0.4})
    orbit = KeplerOrbit.from_config(cfg.orbit)
    enc = codec.TargetEncoder()
    for t in (0.0, 37.3, 1234.5, 5000.0):
        r, v = orbit.eci_state(t)
        data = enc.encode(seconds_to_ns(t), r, v)
        stamp, tgt = codec.decode_target(data, orbit.mu)
        assert tgt == TargetState.from_eci(r, v, orbit.mu)          # identical numbers, not just close
        msg = deserialize_message(data, Odometry)
        assert (msg.header.frame_id, msg.child_frame_id) == ("eci", "target_lvlh")
        C = lvlh_dcm(r, v)
        q = msg.pose.pose.orientation
        q = np.array([q.x, q.y, q.z, q.w])
        for axis in range(3):   # the active rotation takes eci axis i onto LVLH axis i (row i of C)
            np.testing.assert_allclose(quat_rotate(q, np.eye(3)[axis]), C[axis], atol=1e-12)
        lin = msg.twist.twist.linear
        np.testing.assert_allclose([lin.x, lin.y, lin.z], C @ v, rtol=1e-12, atol=1e-9)   # = C_lvlh<-eci V_t
        assert msg.twist.twist.angular.z == tgt.nu_dot


def test_wrench_and_clock_encoders_are_rclpy_serialization():
    u = RNG.normal(size=6)
    data = codec.WrenchEncoder().encode(42_000_000_000, u)
    assert deserialize_message(data, WrenchStamped) == wrench_msg(42_000_000_000, u)
    stamp, u_back = codec.decode_wrench_command(serialize_message(wrench_msg(7, u)))
    assert stamp == 7 and np.array_equal(u_back, u)
    clock = deserialize_message(cdr.encode_clock(3_250_000_000), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (3, 250_000_000)
    assert cdr.decode_clock(serialize_message(clock)) == 3_250_000_000


def test_decoders_compute_offsets_from_the_frame_ids():
    """Other frame-id lengths shift every number; the decoder must follow, and refuse the frames."""
    x = random_state()
    msg = odometry_msg(5, "lvlh_of_a_longer_name", "b", *relative_state_fields(x))
    stamp, frame, child, vals = cdr.decode_odometry(serialize_message(msg))
    assert (stamp, frame, child) == (5, "lvlh_of_a_longer_name", "b")
    assert vals[0] == msg.pose.pose.position.x and vals[12] == msg.twist.twist.angular.z
    with pytest.raises(cdr.WireError, match="target_lvlh") as exc:
        codec.decode_relative_state(serialize_message(msg))
    assert exc.value.reason == "wrong_frame"
    w = wrench_msg(1, np.ones(6))
    w.header.frame_id = "world"
    with pytest.raises(cdr.WireError, match="pursuer_body"):
        codec.decode_wrench_command(serialize_message(w))


def test_big_endian_and_foreign_encapsulations():
    """Big-endian CDR is decoded; an XCDR2 header is refused by name (unsupported_encoding)."""
    x = random_state()
    le = codec.RelativeStateEncoder().encode(99, x)
    with pytest.raises(cdr.WireError) as exc:
        cdr.decode_odometry(b"\x00\x07\x00\x00" + le[4:])
    assert exc.value.reason == "unsupported_encoding"
    _, _, _, vals = cdr.decode_odometry(le)
    be = bytearray(b"\x00\x00\x00\x00")
    be += struct.pack(">iI", 0, 99)
    for s in ("target_lvlh", "pursuer_body"):
        while (len(be) - 4) % 4:
            be += b"\x00"
        raw = s.encode() + b"\x00"
        be += struct.pack(">I", len(raw)) + raw
    while (len(be) - 4) % 8:
        be += b"\x00"
    be += struct.pack(">7d", *vals[0:7]) + b"\x00" * 8 * 36 + struct.pack(">6d", *vals[7:13]) + b"\x00" * 8 * 36
    stamp, x_be = codec.decode_relative_state(bytes(be))
    assert stamp == 99
    np.testing.assert_array_equal(x_be, codec.decode_relative_state(le)[1])


def test_diagnostic_values_decoder():
    msg = DiagnosticArray()
    set_stamp(msg.header.stamp, 2_300_000_000)
    msg.status = [DiagnosticStatus(name="adaptive_controller", message="full", hardware_id="p",
                                   values=[KeyValue(key="h", value="0.25"), KeyValue(key="W_norm", value="1e-3")]),
                  DiagnosticStatus(name="other")]
    stamp, values = cdr.decode_diagnostic_values(serialize_message(msg))
    assert stamp == 2_300_000_000 and values == {"h": "0.25", "W_norm": "1e-3"}


_NO_NUL = st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",))   # NUL ends a CDR string; UTF-8


@given(st.lists(st.text(_NO_NUL, max_size=12), min_size=1, max_size=30), st.text(_NO_NUL, max_size=40),
       st.integers(0, 2), st.integers(0, 2**40))
def test_diagnostic_writer_is_rclpy_serialization(values, message, level, stamp_ns):
    """The controller's step status bytes (cdr.DiagnosticWriter) read back by rclpy as the message it
    would have built, of the same length; and the decoder reads rclpy's bytes of it."""
    keys = [f"k{i}" for i in range(len(values))]
    data = cdr.DiagnosticWriter("adaptive_controller", "pursuer", keys).encode(stamp_ns, level, message, values)
    ref = DiagnosticArray()
    set_stamp(ref.header.stamp, stamp_ns)
    ref.status = [DiagnosticStatus(level=bytes([level]), name="adaptive_controller", message=message,
                                   hardware_id="pursuer",
                                   values=[KeyValue(key=k, value=v) for k, v in zip(keys, values)])]
    assert deserialize_message(data, DiagnosticArray) == ref
    assert len(data) == len(serialize_message(ref))
    assert cdr.decode_diagnostic(serialize_message(ref)) == cdr.decode_diagnostic(data) == (
        stamp_ns, "adaptive_controller", dict(zip(keys, values)))


# --- hostile bytes ---------------------------------------------------------------------------

def _status_bytes() -> bytes:
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(name="c", values=[KeyValue(key=f"k{i}", value=str(i)) for i in range(30)])]
    return serialize_message(msg)


DECODERS = {
    "estimate": (lambda d: codec.decode_relative_state(d), codec.RelativeStateEncoder().encode(7, random_state())),
    "target": (lambda d: codec.decode_target(d, 3.986e14),
               codec.TargetEncoder().encode(7, np.array([7e6, 1.0, 2.0]), np.array([0.0, 7.5e3, 1.0]))),
    "wrench": (codec.decode_wrench_command, codec.WrenchEncoder().encode(7, np.ones(6))),
    "clock": (cdr.decode_clock, cdr.encode_clock(7)),
    "status": (cdr.decode_diagnostic_values, _status_bytes()),
}


def _refused_or_decoded(decode, data):
    try:
        decode(data)
    except cdr.WireError as exc:
        assert exc.reason and str(exc), exc
        return exc.reason
    return None


@pytest.mark.parametrize("kind", sorted(DECODERS))
def test_every_truncation_and_every_byte_flip_is_decoded_or_refused(kind):
    decode, good = DECODERS[kind]
    assert _refused_or_decoded(decode, good) is None
    reasons = {_refused_or_decoded(decode, good[:n]) for n in range(len(good))}
    assert None not in reasons, "a truncated message was taken as whole"
    for i in range(len(good)):
        for flip in (0x01, 0x80, 0xFF):
            data = bytearray(good)
            data[i] ^= flip
            _refused_or_decoded(decode, bytes(data))          # any outcome but another exception
    if kind != "status":                  # (a DiagnosticArray's first status is read; more may follow)
        assert _refused_or_decoded(decode, good + b"\x00" * 64) in ("malformed", "oversized")   # trailing bytes


@pytest.mark.parametrize("kind", sorted(DECODERS))
@given(data=st.binary(max_size=2048))
def test_random_bytes_are_decoded_or_refused(kind, data):
    _refused_or_decoded(DECODERS[kind][0], data)


@pytest.mark.parametrize("kind", sorted(DECODERS))
def test_oversized_messages_are_refused_by_name(kind):
    decode, good = DECODERS[kind]
    assert _refused_or_decoded(decode, good + b"\x00" * 200_000) == "oversized"


def test_nan_inf_and_zero_quaternion_are_refused():
    fields = list(relative_state_fields(random_state()))
    for i, bad in ((0, [np.nan, 0, 0]), (2, [0, np.inf, 0]), (1, [0, 0, 0, 0])):
        f = [np.array(a, float) for a in fields]
        f[i] = np.array(bad, float)
        data = cdr.OdometryWriter("target_lvlh", "pursuer_body").encode(3, *f)
        assert _refused_or_decoded(codec.decode_relative_state, data) in ("non_finite", "not_a_rotation")


# --- the private rclpy adapter and the shipped parameter file --------------------------------

def test_private_rclpy_adapter():
    """rvd_ros.rclpy_private on a real node: the overrides it reads, a message it takes, a lifecycle state."""
    import rclpy
    from rclpy.context import Context
    from rclpy.lifecycle import LifecycleNode
    from rclpy.signals import SignalHandlerOptions
    from rvd_ros.rclpy_private import lifecycle_state, parameter_overrides, release_lifecycle, take

    ctx = Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", "-p", "scenario.timing.duration_s:=5.0", "-p", "k1:=[]"],
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node("adapter_probe", context=ctx)
        over = parameter_overrides(node)
        assert over["scenario.timing.duration_s"] == 5.0
        sub = node.create_subscription(Clock, "/adapter_probe_clock", lambda m: None, 10, raw=True)
        pub = node.create_publisher(Clock, "/adapter_probe_clock", 10)
        pub.publish(cdr.encode_clock(123))
        import time
        deadline = time.monotonic() + 5
        taken = None
        while taken is None and time.monotonic() < deadline:
            taken = take(sub)
            time.sleep(0.01)
        assert taken is not None and cdr.decode_clock(taken[0]) == 123 and "received_timestamp" in taken[1]
        node.destroy_node()
        managed = LifecycleNode("adapter_probe_lc", context=ctx)
        assert lifecycle_state(managed) == "unconfigured"
        managed.trigger_configure()
        assert lifecycle_state(managed) == "inactive"
        managed.trigger_activate()
        assert lifecycle_state(managed) == "active"
        managed.destroy_node()
        release_lifecycle(managed)                    # its state machine too (it held the node)
        release_lifecycle(node)                       # a plain node: nothing to do
    finally:
        rclpy.shutdown(context=ctx)


def test_shipped_parameter_file_is_the_dataclass_defaults():
    text = (PKG / "config" / "scenario.yaml").read_text()
    assert text == SHIPPED_HEADER + params_file_text(), \
        "regenerate: python -m rvd.params.nodes > ros2_ws/src/rvd_ros/config/scenario.yaml"
    doc = yaml.safe_load(text)
    assert doc["/**"] == yaml.safe_load(ScenarioConfig().to_yaml())["/**"]
    assert load_scenario(PKG / "config" / "scenario.yaml") == ScenarioConfig()

    def flat(d, prefix=""):         # dotted names are written nested (guard: {max_age_s: ...})
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out
    for node, spec in NODE_PARAMETERS.items():
        params = flat(doc[node]["ros__parameters"])
        expected = {k: p.default for k, p in {**COMMON_PARAMETERS, **spec}.items()}
        assert {k: v for k, v in params.items() if k != "use_sim_time"} == expected
        assert params.get("use_sim_time", False) == runs_on_sim_time(node)
