"""The 3D scene (rvd.report.scene), its MarkerArray CDR (rvd.wire.markers) and the Foxglove layout, without DDS.

* The bytes decode, with mcap_ros2's reader built from the installed ros2msg schema (what a bag and
  the live view advertise) and with rclpy's deserializer, into the markers that were built: header
  (stamp, target_lvlh), namespaces and ids, types, poses, scales, colours, points and text.
* Geometry against an independent truth (scipy's Rotation of the wire quaternion [x, y, z, w]):
  the pursuer's box sits at R^T r with the attitude of sigma (its body axes are R^T e_i), the force
  arrow is R^T f scaled, the trail keeps at most trail_points positions, the cone's generators make
  the half-angle with the docking axis and end on the rim at its length.
* Bad settings are refused (zero docking axis, a half-angle outside (0, 90)) and a scene larger than
  rvd.wire's limit for the type is an error, never a message.
* docs/foxglove/rvd_layout.json: every panel of the mosaic is configured; the 3D panel follows
  target_lvlh and shows /rvd/scene; every plotted message path names a topic of rvd.wire (or the
  layout's own script output) and resolves, field by field, on a message decoded with the
  advertised schema.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic
from scipy.spatial.transform import Rotation

from rvd.dynamics.attitude import mrp_to_dcm, mrp_to_quat
from rvd.params.nodes import NODE_PARAMETERS, check_values
from rvd.params.scenario import ConfigError
from rvd.params.scene import SceneConfig
from rvd.recording.schemas import message_schema
from rvd.report.scene import SceneBuilder
from rvd.wire.codec import RelativeStateEncoder, WrenchEncoder
from rvd.wire.markers import TYPE, encode_marker_array
from rvd.wire.names import TOPIC_TYPES

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "rvd_layout.json"
X = np.array([20.0, 10.0, -10.0, -0.3, -0.4, 0.2, 0.5, -0.5, 0.1, 0.01, -0.02, 0.03])
U = np.array([3.0, -4.0, 12.0, 0.5, 0.1, -0.2])


def decode(data: bytes, type_name: str = TYPE):
    s = message_schema(type_name)
    return generate_dynamic(s.name, s.text)[s.name](data)


def test_marker_array_bytes_decode_to_the_markers_built():
    b = SceneBuilder()
    for i in range(5):
        markers = b.markers(X + 0.1 * i, U)
    data = encode_marker_array(12_300_000_007, "target_lvlh", markers)
    got = decode(data).markers
    assert len(got) == len(markers)
    for m, g in zip(markers, got):
        assert (g.header.stamp.sec, g.header.stamp.nanosec, g.header.frame_id) == (
            12,
            300_000_007,
            "target_lvlh",
        )
        assert (g.ns, g.id, g.type, g.action, g.text) == (m.ns, m.id, m.type, 0, m.text)
        p, q = g.pose.position, g.pose.orientation
        assert np.allclose([p.x, p.y, p.z, q.x, q.y, q.z, q.w], [*m.position, *m.orientation], rtol=0, atol=0)
        assert np.allclose([g.scale.x, g.scale.y, g.scale.z], m.scale, rtol=0, atol=0)
        assert np.allclose([g.color.r, g.color.g, g.color.b, g.color.a], m.color, atol=1e-7)
        assert np.array_equal(np.array([[pt.x, pt.y, pt.z] for pt in g.points]).reshape(-1, 3), m.points)
        assert (g.lifetime.sec, g.frame_locked, len(g.colors), g.mesh_resource) == (0, False, 0, "")
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    ros = deserialize_message(data, MarkerArray)
    assert [(m.ns, m.id, len(m.points)) for m in ros.markers] == [
        (m.ns, m.id, len(m.points)) for m in markers
    ]


def test_geometry_against_an_independent_rotation():
    cfg = SceneConfig(
        trail_points=3,
        force_scale_m_per_N=0.5,
        docking_axis=(0.0, 2.0, 0.0),
        cone_half_angle_deg=20.0,
        cone_length_m=10.0,
    )
    b = SceneBuilder(cfg)
    for i in range(5):
        mk = {(m.ns, m.id): m for m in b.markers(X, U)}
    R = mrp_to_dcm(np.ascontiguousarray(X[3:6]))
    rot = Rotation.from_quat(mrp_to_quat(np.ascontiguousarray(X[3:6])))  # scipy: [x, y, z, w], active
    body = mk[("bodies", 1)]
    assert np.allclose(body.position, R.T @ X[0:3], atol=1e-12)
    assert np.allclose(rot.apply(np.eye(3)), (R.T @ np.eye(3)).T, atol=1e-12)  # body axes e_i -> R^T e_i
    assert np.allclose(Rotation.from_quat(body.orientation).as_matrix(), R.T, atol=1e-12)
    a, tip = mk[("force", 0)].points
    assert np.allclose(tip - a, 0.5 * rot.apply(U[0:3]), atol=1e-12) and np.allclose(a, body.position)
    assert len(mk[("trail", 0)].points) == 3
    axis = np.array([0.0, 1.0, 0.0])
    assert np.allclose(mk[("docking", 0)].points[1], 10.0 * axis)
    lines = mk[("docking", 1)].points.reshape(-1, 2, 3)
    generators = [seg for seg in lines if np.allclose(seg[0], 0)]
    assert len(generators) >= 8
    for _, end in generators:
        assert math.isclose(math.degrees(math.acos(end @ axis / np.linalg.norm(end))), 20.0, abs_tol=1e-9)
        assert math.isclose(end @ axis, 10.0, abs_tol=1e-9)


def test_bad_settings_and_oversized_scenes_are_refused():
    with pytest.raises(ValueError):
        SceneBuilder(SceneConfig(docking_axis=(0.0, 0.0, 0.0)))
    with pytest.raises(ValueError):
        SceneBuilder(SceneConfig(cone_half_angle_deg=95.0))
    for name, bad in (
        ("docking_axis", [0, 0, 0]),
        ("cone_half_angle_deg", 0.0),
        ("trail_points", 0),
        ("pursuer_size_m", [1.0, -1.0, 1.0]),
        ("period_s", -1.0),
    ):
        with pytest.raises(ConfigError, match=name):
            check_values("scene_publisher", NODE_PARAMETERS["scene_publisher"], {name: bad})
    for name, bad in (("port", 70000), ("address", "a b"), ("topics", ["/nope"])):
        with pytest.raises(ConfigError, match=name):
            check_values("live_view", NODE_PARAMETERS["live_view"], {name: bad})
    # a scene larger than the MarkerArray limit: a trail of 12000 points (built directly: growing it one
    # call at a time is quadratic, 90 s on a loaded machine, for the same check of the encoder)
    markers = SceneBuilder(SceneConfig(trail_points=20000)).markers(X, U)
    trail = next(m for m in markers if m.ns == "trail")
    trail.points = X[0:3] + 1e-3 * np.arange(12000)[:, None]
    with pytest.raises(ValueError, match="more than the"):
        encode_marker_array(0, "target_lvlh", markers)


def _resolve(msg, fields: str):
    for f in fields.split("."):
        msg = getattr(msg, f)
    return msg


def test_the_layout_plots_fields_that_exist():
    doc = json.loads(LAYOUT.read_text())
    cfg = doc["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(doc["layout"])) == set(cfg)
    three_d = next(v for k, v in cfg.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "target_lvlh" and three_d["topics"]["/rvd/scene"]["visible"]
    script = next(iter(doc["userNodes"].values()))["sourceCode"]
    samples = {
        "/rvd/relative/truth": decode(
            RelativeStateEncoder().encode(5, X), TOPIC_TYPES["/rvd/relative/truth"]
        ),
        "/rvd/wrench_cmd": decode(WrenchEncoder().encode(5, U), TOPIC_TYPES["/rvd/wrench_cmd"]),
    }
    paths = [p["value"] for v in cfg.values() for p in v.get("paths", [])]
    assert len(paths) >= 12
    for path in paths:
        topic, _, fields = path.partition(".")
        if topic.startswith("/studio_script/"):
            assert f'"{topic}"' in script and f"{fields}" in script, path  # the script's own output
            continue
        assert topic in TOPIC_TYPES, path
        if topic in samples:
            assert isinstance(_resolve(samples[topic], fields), float), path
    for key in ("range_m", "sigma_x", "sigma_norm", "h"):
        assert f"{key}" in script
