"""rvd_ros conversions and CDR codec, and the shipped parameter file (no DDS, no processes).

What is validated and why:

* the hand-written CDR bytes the nodes publish are exactly rclpy's serialization of the same
  message (checked by deserializing both ways: padding bytes may differ), and the fast decoders
  read rclpy-serialized messages back to the same numbers, including other frame-id lengths and
  big-endian data (through the fallback) - a third-party node only ever sees standard CDR;
* the relative state survives the wire: position in target_lvlh = R^T r, quaternion of
  mrp_to_quat, velocities in pursuer_body; round trip to 1e-15, and against an independent
  quaternion rotation (not mrp_to_dcm) for the frame of the position;
* the target message gives the controller the very TargetState of the in-process loop
  (``TargetState.from_eci``), bit for bit, and its quaternion rotates eci axes onto LVLH axes;
* the shipped config/scenario.yaml is the dataclass defaults plus the nodes' defaults (one source
  of truth), and loads with rvd.config to ScenarioConfig().
"""
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros2_ws" / "src" / "rvd_ros"
sys.path.insert(0, str(PKG))

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from rvd.config import ScenarioConfig, load_scenario  # noqa: E402
from rvd.orbit import KeplerOrbit, TargetState, lvlh_dcm  # noqa: E402
from rvd_ros import cdr, conversions as cv  # noqa: E402
from rvd_ros.params import NODE_PARAMETERS, params_file_text  # noqa: E402

RNG = np.random.default_rng(7)


def random_state():
    sigma = RNG.normal(size=3)
    sigma *= RNG.uniform(0.05, 1.0) / np.linalg.norm(sigma)
    return np.concatenate([RNG.normal(scale=20, size=3), sigma, RNG.normal(size=3), RNG.normal(scale=0.1, size=3)])


def quat_rotate(q, v):
    """Active rotation of v by the unit quaternion q = [x, y, z, w] (Hamilton), independent of rvd."""
    qv, w = np.asarray(q[:3]), q[3]
    return v + 2.0 * np.cross(qv, np.cross(qv, v) + w * v)


@pytest.mark.parametrize("stamp_ns", [0, 100_000_000, 123 * 1_000_000_000 + 456_789, 2**31 * 10**9 - 1])
def test_stamps_round_trip(stamp_ns):
    msg = Odometry()
    cv.set_stamp(msg.header.stamp, stamp_ns)
    assert cv.stamp_to_ns(msg.header.stamp) == stamp_ns
    assert 0 <= msg.header.stamp.nanosec < 10**9
    if stamp_ns < 2**53:   # seconds as a float hold every nanosecond up to 2^53 ns (104 days)
        assert cv.seconds_to_ns(cv.ns_to_seconds(stamp_ns)) == stamp_ns


def test_relative_state_encoder_is_rclpy_serialization():
    x = random_state()
    data = cv.RelativeStateEncoder().encode(1_500_000_000, x)
    ours = deserialize_message(data, Odometry)
    ref = cv.relative_state_msg(1_500_000_000, x)
    assert ours == ref
    assert len(data) == len(serialize_message(ref))
    stamp, x_back = cv.relative_state_from_cdr(serialize_message(ref))
    assert stamp == 1_500_000_000
    np.testing.assert_allclose(x_back, x, rtol=0, atol=1e-13)


def test_relative_state_frames_and_signs():
    """position = R^T r in target_lvlh: rotating it by the quaternion (tb -> pb axes) gives back r in pb."""
    for _ in range(20):
        x = random_state()
        pos, q, v, w = cv.relative_state_fields(x)
        assert np.isclose(np.linalg.norm(q), 1.0) and q[3] >= 0
        # the quaternion maps tb axes onto pb axes: pb components of a tb vector = q^* v q
        r_pb = quat_rotate(np.array([-q[0], -q[1], -q[2], q[3]]), pos)
        np.testing.assert_allclose(r_pb, x[0:3], atol=1e-12)
        np.testing.assert_array_equal(v, x[6:9])
        np.testing.assert_array_equal(w, x[9:12])
        np.testing.assert_allclose(cv.relative_state_from_fields(pos, q, v, w), x, atol=1e-13)


def test_target_message_gives_the_in_process_target_state():
    cfg = ScenarioConfig().with_overrides(orbit={"inclination_rad": 0.7, "raan_rad": 1.1, "arg_perigee_rad": 0.4})
    orbit = KeplerOrbit.from_config(cfg.orbit)
    enc = cv.TargetEncoder()
    for t in (0.0, 37.3, 1234.5, 5000.0):
        r, v = orbit.eci_state(t)
        data = enc.encode(cv.seconds_to_ns(t), r, v)
        stamp, tgt = cv.target_from_cdr(data, orbit.mu)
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
    data = cv.WrenchEncoder().encode(42_000_000_000, u)
    assert deserialize_message(data, WrenchStamped) == cv.wrench_msg(42_000_000_000, u)
    stamp, u_back = cv.wrench_from_cdr(serialize_message(cv.wrench_msg(7, u)))
    assert stamp == 7 and np.array_equal(u_back, u)
    clock = deserialize_message(cdr.encode_clock(3_250_000_000), Clock)
    assert (clock.clock.sec, clock.clock.nanosec) == (3, 250_000_000)


def test_decoders_compute_offsets_from_the_frame_ids():
    """Other frame-id lengths shift every number; the decoder must follow, and reject the frames."""
    msg = cv.relative_state_msg(5, random_state())
    msg.header.frame_id, msg.child_frame_id = "lvlh_of_a_longer_name", "b"
    stamp, frame, child, vals = cdr.decode_odometry(serialize_message(msg))
    assert (stamp, frame, child) == (5, "lvlh_of_a_longer_name", "b")
    assert vals[0] == msg.pose.pose.position.x and vals[12] == msg.twist.twist.angular.z
    with pytest.raises(cv.FrameError, match="target_lvlh"):
        cv.relative_state_from_cdr(serialize_message(msg))
    w = cv.wrench_msg(1, np.ones(6))
    w.header.frame_id = "world"
    with pytest.raises(cv.FrameError, match="pursuer_body"):
        cv.wrench_from_cdr(serialize_message(w))


def test_big_endian_and_foreign_encapsulations():
    """Big-endian CDR is decoded; a non-plain-CDR header goes through rclpy's deserializer."""
    x = random_state()
    le = cv.RelativeStateEncoder().encode(99, x)
    with pytest.raises(cdr.CdrError):
        cdr.decode_odometry(b"\x00\x07\x00\x00" + le[4:])
    # hand-made big-endian copy of the header and the numbers
    import struct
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
    stamp, x_be = cv.relative_state_from_cdr(bytes(be))
    assert stamp == 99
    np.testing.assert_array_equal(x_be, cv.relative_state_from_cdr(le)[1])


def test_diagnostic_values_decoder():
    msg = DiagnosticArray()
    cv.set_stamp(msg.header.stamp, 2_300_000_000)
    msg.status = [DiagnosticStatus(name="adaptive_controller", message="full", hardware_id="p",
                                   values=[KeyValue(key="h", value="0.25"), KeyValue(key="W_norm", value="1e-3")]),
                  DiagnosticStatus(name="other")]
    stamp, values = cdr.decode_diagnostic_values(serialize_message(msg))
    assert stamp == 2_300_000_000 and values == {"h": "0.25", "W_norm": "1e-3"}


def test_shipped_parameter_file_is_the_dataclass_defaults():
    text = (PKG / "config" / "scenario.yaml").read_text()
    body = "".join(line + "\n" for line in text.splitlines() if not line.startswith("#"))
    assert body == params_file_text(), "regenerate: python -m rvd_ros.params > config/scenario.yaml"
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
        assert {k: v for k, v in params.items() if k != "use_sim_time"} == {k: p.default for k, p in spec.items()}
        assert params.get("use_sim_time", False) == (node != "plant_sim")
