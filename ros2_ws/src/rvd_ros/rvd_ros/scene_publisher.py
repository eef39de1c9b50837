"""Node ``scene_publisher``: the 3D scene of the approach on ``/rvd/scene`` (MarkerArray).

Every ``period_s`` of simulated time (the stamps of ``/rvd/relative/truth``: a scene at each
truth stamp that crosses a multiple of the period) it publishes the markers of
:class:`rvd.report.scene.SceneBuilder` in frame ``target_lvlh``, stamped with that truth's stamp:
both bodies as boxes with their attitude, the docking axis and the approach cone, the pursuer's
trail, the force vector of the wrench that answers that stamp (``/rvd/wrench_cmd``; the
latest earlier one if it never comes). The CDR is :mod:`rvd.wire.markers`'s, published
pre-serialized.

Meant to run in the plant's process (``compose plant_sim scene_publisher ...``, the launcher's
default): Fast DDS hands it the truth and the wrench inside the process. Like the recorder, it
wakes for no message: its subscriptions belong to a second node, ``scene_publisher_io``, that
no executor spins, and a timer takes what they hold every ``take_period_s`` of wall time. A
truth stamp older than the last one (a new run of the plant) restarts the trail. Undecodable
messages are counted (``refused``) and skipped.
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rvd.base.refusals import Refusals
from rvd.params.nodes import SCENE_PARAMETERS, scene_config
from rvd.params.scenario import ConfigError
from rvd.report.scene import SceneBuilder
from rvd.wire.codec import WireError, decode_relative_state, decode_wrench_command
from rvd.wire.markers import encode_marker_array
from rvd.wire.names import LVLH_FRAME, SCENE_TOPIC, TRUTH_TOPIC, WRENCH_TOPIC, seconds_to_ns
from visualization_msgs.msg import MarkerArray

from .graph_guard import GraphGuard
from .interfaces import LOOP_QOS
from .io_node import io_node, never, take_all
from .params import read_parameters
from .runtime import guarded, log, run

#: Reliable like the loop (the plant counts this reader as matched), deep enough for a take period.
INPUT_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    durability=DurabilityPolicy.VOLATILE,
)
WRENCHES_KEPT = 256


class ScenePublisher(Node):
    """Takes truth and wrench in batches; a MarkerArray per ``period_s`` of simulated time."""

    def __init__(self):
        super().__init__('scene_publisher')
        self.cfg, p = read_parameters(self, SCENE_PARAMETERS)
        self.exit_code = None
        try:
            self.builder = SceneBuilder(scene_config(p))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.period_ns = seconds_to_ns(p['period_s'])
        self.refusals = Refusals()
        self.published = 0
        self._next_ns = 0
        self._last_ns = -1
        self._next_scene = None  # (stamp, x) of the next scene, waiting for its wrench
        self._wrenches: dict[int, np.ndarray] = {}
        self._io = io_node(self)
        self._truth = self._io.create_subscription(
            Odometry, TRUTH_TOPIC, never, INPUT_QOS, raw=True
        )
        self._wrench = self._io.create_subscription(
            WrenchStamped, WRENCH_TOPIC, never, INPUT_QOS, raw=True
        )
        self._pub = self.create_publisher(MarkerArray, SCENE_TOPIC, LOOP_QOS)
        self.guard = GraphGuard(self, p)
        self.create_timer(
            p['take_period_s'],
            guarded(self, self.step, 'scene'),
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )

    def step(self) -> int:
        """Take what arrived; publish the scenes it completes. Returns how many were published."""
        for data in take_all(self._wrench):
            try:
                stamp, u = decode_wrench_command(data)
            except WireError as exc:
                self.refusals.count(exc.reason)
                continue
            if np.isfinite(u).all():
                self._wrenches[stamp] = u
        while len(self._wrenches) > WRENCHES_KEPT:
            del self._wrenches[min(self._wrenches)]
        n = 0
        truths = []
        for data in take_all(self._truth):
            try:
                truths.append(decode_relative_state(data))
            except WireError as exc:
                self.refusals.count(exc.reason)
        for stamp, x in truths:
            if stamp < self._last_ns:  # a new run of the plant: a new trail
                self.builder.reset()
                self._next_scene, self._next_ns, self._wrenches = None, 0, {}
            self._last_ns = stamp
            if self._next_scene is not None and stamp > self._next_scene[0]:
                n += self._publish(
                    *self._next_scene
                )  # a later truth: its wrench is not coming any more
            if stamp >= self._next_ns:
                self._next_scene = (stamp, x)
                self._next_ns = (stamp // self.period_ns + 1) * self.period_ns
        if self._next_scene is not None and self._next_scene[0] in self._wrenches:
            n += self._publish(*self._next_scene)
        return n

    def _wrench_for(self, stamp: int) -> np.ndarray:
        if stamp in self._wrenches:
            return self._wrenches[stamp]
        earlier = [s for s in self._wrenches if s <= stamp]
        return self._wrenches[max(earlier)] if earlier else np.zeros(6)

    def _publish(self, stamp: int, x) -> int:
        self._next_scene = None
        self._pub.publish(
            encode_marker_array(
                stamp, LVLH_FRAME, self.builder.markers(x, self._wrench_for(stamp))
            )
        )
        self.published += 1
        return 1

    def close(self, interrupted: bool) -> None:
        if rclpy.ok():
            self.step()
            if self._next_scene is not None:
                self._publish(*self._next_scene)
        log(
            self,
            f'{self.published} scenes published on {SCENE_TOPIC}'
            + (f'; refused {self.refusals.summary()}' if self.refusals.total else ''),
        )
        self._io.destroy_node()


def main(args=None) -> int:
    sys.exit(run(ScenePublisher, 'scene_publisher', args))


if __name__ == '__main__':
    main()
