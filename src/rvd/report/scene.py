"""The 3D scene of an approach as plain data: markers in ``target_lvlh`` from the relative state (ROS-free).

From x = [r, sigma, v, omega] (r in pursuer_body components, sigma the MRP of pursuer_body
relative to target_lvlh, docs/interfaces.md) and the applied wrench u = [f, tau] (pursuer_body):

* ``bodies/0`` the target, a box at the origin with the axes of target_lvlh (the target body
  frame is its LVLH frame); ``bodies/1`` the pursuer, a box at p = R^T r with the orientation
  mrp_to_quat(sigma) (R = mrp_to_dcm(sigma) maps tb -> pb components, so R^T maps back);
* ``docking/0`` the docking axis, an arrow from the target's centre along ``docking_axis``
  (target_lvlh); ``docking/1`` the approach cone around it (apex at the target's centre,
  half-angle ``cone_half_angle_deg``, length ``cone_length_m``), drawn as lines;
* ``trail/0`` the pursuer's past positions (a line strip, the last ``trail_points`` scenes);
* ``force/0`` the force vector, an arrow from p along R^T f, ``force_scale_m_per_N`` m per N;
* ``label/0`` a text above the pursuer: t, ||r||, ||f||.

The scenario has no docking port: its goal is r = 0, sigma = 0 (the pursuer's centre on the
target's, axes aligned); the docking axis and the cone are a display convention given by the
parameters. :mod:`rvd.wire.markers` turns the markers into visualization_msgs/MarkerArray CDR.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rvd.dynamics.attitude import mrp_to_dcm, mrp_to_quat
from rvd.params.scene import SceneConfig

# visualization_msgs/Marker types used here
ARROW, CUBE, LINE_STRIP, LINE_LIST, TEXT_VIEW_FACING = 0, 1, 4, 5, 9
IDENTITY = (0.0, 0.0, 0.0, 1.0)


@dataclass
class Marker:
    """One visualization_msgs/Marker, as plain numbers (frame target_lvlh, lifetime forever, action ADD)."""
    ns: str
    id: int
    type: int
    position: tuple = (0.0, 0.0, 0.0)
    orientation: tuple = IDENTITY          # [x, y, z, w]
    scale: tuple = (1.0, 1.0, 1.0)
    color: tuple = (1.0, 1.0, 1.0, 1.0)    # r, g, b, a in [0, 1]
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    text: str = ""


def _perpendicular(a: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector a."""
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    p = np.cross(a, e)
    return p / np.linalg.norm(p)


def cone_lines(axis: np.ndarray, half_angle_rad: float, length_m: float, generators: int = 12,
               rim_segments: int = 36) -> np.ndarray:
    """LINE_LIST points (2n, 3) of a cone with apex at the origin: generator lines, then the rim circle."""
    u = _perpendicular(axis)
    w = np.cross(axis, u)
    radius = length_m * math.tan(half_angle_rad)
    centre = length_m * axis

    def rim(phi):
        return centre + radius * (math.cos(phi) * u + math.sin(phi) * w)

    pts = []
    for i in range(generators):
        pts += [np.zeros(3), rim(2 * math.pi * i / generators)]
    for i in range(rim_segments):
        pts += [rim(2 * math.pi * i / rim_segments), rim(2 * math.pi * (i + 1) / rim_segments)]
    return np.array(pts)


class SceneBuilder:
    """The markers of each scene; keeps the trail between calls."""

    def __init__(self, cfg: SceneConfig | None = None):
        self.cfg = cfg = cfg or SceneConfig()
        axis = cfg.axis()
        if not 0.0 < cfg.cone_half_angle_deg < 90.0 or not cfg.cone_length_m > 0:
            raise ValueError("cone_half_angle_deg must be in (0, 90) and cone_length_m > 0")
        self._trail: deque = deque(maxlen=max(2, int(cfg.trail_points)))
        L = cfg.cone_length_m
        self._static = [
            Marker("bodies", 0, CUBE, scale=tuple(cfg.target_size_m), color=(0.75, 0.75, 0.78, 0.9)),
            Marker("docking", 0, ARROW, scale=(0.08, 0.25, 0.5), color=(0.2, 0.8, 0.2, 1.0),
                   points=np.array([np.zeros(3), L * axis])),
            Marker("docking", 1, LINE_LIST, scale=(0.03, 0.0, 0.0), color=(0.2, 0.8, 0.2, 0.5),
                   points=cone_lines(axis, math.radians(cfg.cone_half_angle_deg), L)),
        ]

    def reset(self) -> None:
        self._trail.clear()

    def markers(self, x, u) -> list[Marker]:
        """The scene of state x (12,) and applied wrench u (6,) (pursuer_body components)."""
        x = np.asarray(x, dtype=float)
        sigma = np.ascontiguousarray(x[3:6])
        Rt = mrp_to_dcm(sigma).T                          # pb -> tb components
        p = Rt @ x[0:3]
        f = np.asarray(u, dtype=float)[0:3]
        self._trail.append(p)
        cfg = self.cfg
        return self._static + [
            Marker("bodies", 1, CUBE, position=tuple(p), orientation=tuple(mrp_to_quat(sigma)),
                   scale=tuple(cfg.pursuer_size_m), color=(0.2, 0.45, 0.95, 0.95)),
            Marker("trail", 0, LINE_STRIP, scale=(0.05, 0.0, 0.0), color=(0.95, 0.75, 0.1, 0.9),
                   points=np.array(self._trail)),
            Marker("force", 0, ARROW, scale=(0.06, 0.18, 0.3), color=(0.95, 0.2, 0.2, 1.0),
                   points=np.array([p, p + cfg.force_scale_m_per_N * (Rt @ f)])),
            Marker("label", 0, TEXT_VIEW_FACING, position=(p[0], p[1], p[2] + 1.2), scale=(0.0, 0.0, 0.5),
                   text=f"|r| {np.linalg.norm(x[0:3]):.2f} m, |f| {np.linalg.norm(f):.2f} N"),
        ]
