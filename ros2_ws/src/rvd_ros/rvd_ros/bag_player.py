"""Executable ``bag_player``: republish a recorded bag onto DDS with its original timing.

    bag_player BAG [--rate R] [--start-offset S] [--topics T [T ...]] [--loop]
               [--wait-for-subscribers] [--wait-timeout S] [--delay S] [--ros-args ...]

``rvd-replay BAG ...`` execs this. BAG is a bag directory or its .mcap file (a killed,
unrepaired one too: it is read up to its last complete chunk). Messages go out in log-time
order, the recorded CDR bytes published as they are (pre-serialized publish), message i at
wall time t0 + (log_time_i - log_time_first) / R after the start; ``--start-offset S`` skips the
first S seconds of log time of the bag. ``/clock`` is a recorded topic like the others: play it
and nodes with ``use_sim_time:=true`` follow the bag's time (the recorder's log time is the
simulated time in a run of scripts/demo.sh).

Each topic gets a publisher of the recorded type with the recorded QoS (channel metadata
``offered_qos_profiles``): reliable unless a recorded publisher was best effort, transient-local
only if all were, keep_last with the recorded depth (10 where DDS reported none).

``--wait-for-subscribers`` holds the start until every played topic has a matched subscriber
(at most ``--wait-timeout`` s), then 0.5 s more (the subscribers' side of discovery), so a node
started just before sees the first message: e.g.

    bag_player runs/X --topics /clock /rvd/target/odom /rvd/relative/estimate \
--wait-for-subscribers

drives a fresh adaptive_controller from a logged estimate stream. At the end the player waits
until reliable subscribers have acknowledged everything (at most 5 s) and exits with code 0;
SIGINT/SIGTERM stop it (code 0). Bad arguments: code 2; an unreadable bag: code 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rvd.cli.helptext import plain
from rvd.wire.names import NS_PER_S as NS

DEFAULT_DEPTH = 10
SLEEP_SLICE_S = 0.1  # longest sleep between checks for a shutdown
SETTLE_S = 0.5  # after every writer sees its reader: time for the readers to see the writers


def bag_topics(bag):
    """Topics of a bag (rvd.recording: finished or not, damaged or not). ROS-free."""
    from rvd.recording import bag_topics as read_topics
    return read_topics(bag)


def bag_span_s(bag) -> float | None:
    """Log-time span of a bag [s] from its MCAP summary (None: an unfinished bag, no summary)."""
    from mcap.reader import make_reader
    from rvd.recording.bag_files import mcap_files

    stats = []
    try:
        for f in mcap_files(bag):
            with open(f, 'rb') as fh:
                summary = make_reader(fh).get_summary()
            if summary is not None and summary.statistics is not None:
                stats.append(summary.statistics)
    except Exception:  # noqa: BLE001 - an unfinished or damaged file: the span is not known
        return None
    if not stats or not any(s.message_count for s in stats):
        return None
    return (max(s.message_end_time for s in stats) - min(s.message_start_time for s in stats)) / NS


def publisher_qos(offered: list):
    """The QoS to replay a topic with, adapted from the recorded offers (as rosbag2's player
    does)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offers = [o for o in offered if isinstance(o, dict)]
    best_effort = any(str(o.get('reliability', '')).lower() == 'best_effort' for o in offers)
    latched = bool(offers) and all(
        str(o.get('durability', '')).lower() == 'transient_local' for o in offers
    )
    depth = max((int(o.get('depth') or 0) for o in offers), default=0) or DEFAULT_DEPTH
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='bag_player',
        description=plain(__doc__.splitlines()[0]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=plain('\n'.join(__doc__.splitlines()[2:])),
    )
    p.add_argument('bag', type=Path, metavar='BAG', help='bag directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='playback rate factor (default 1)')
    p.add_argument(
        '--start-offset', type=float, default=0.0, help='start this many seconds into the bag'
    )
    p.add_argument('--topics', nargs='+', help='republish only these topics (default: all)')
    p.add_argument(
        '--loop', action='store_true', help='play again from the start offset until stopped'
    )
    p.add_argument(
        '--wait-for-subscribers',
        action='store_true',
        help='start once every played topic has a matched subscriber',
    )
    p.add_argument(
        '--wait-timeout', type=float, default=30.0, help='longest wait for subscribers [s]'
    )
    p.add_argument('--delay', type=float, default=0.0, help='wall time to wait before playing [s]')
    return p


class Player:
    """Publishers for the played topics, and the timed playback."""

    def __init__(self, node, args, topics: dict):
        from .io_node import import_message_type

        self.node, self.args = node, args
        self.pubs = {}
        for name, t in topics.items():
            self.pubs[name] = node.create_publisher(import_message_type(t.type_name), name,
                                                    publisher_qos(t.offered))
        self.played = dict.fromkeys(self.pubs, 0)

    def _sleep_until(self, deadline: float) -> bool:
        import rclpy

        while True:
            if not rclpy.ok():
                return False
            left = deadline - time.monotonic()
            if left <= 0:
                return True
            time.sleep(min(left, SLEEP_SLICE_S))

    def wait_for_subscribers(self) -> list[str]:
        """Topics still without a matched subscriber after the wait (empty: all matched).

        Discovery is two-sided: a writer counts a reader as matched before that reader has
        matched the writer, and a reliable reader drops what comes from a writer it does not
        know yet (it asks for it again later, and only for what the writer still keeps). So,
        once every writer has its reader, the start waits SETTLE_S more.
        """
        deadline = time.monotonic() + self.args.wait_timeout
        while True:
            missing = [t for t, p in self.pubs.items() if p.get_subscription_count() < 1]
            if not missing:
                self._sleep_until(time.monotonic() + SETTLE_S)
                return missing
            if (
                not self._sleep_until(min(deadline, time.monotonic() + 0.05))
                or time.monotonic() >= deadline
            ):
                return missing

    def play_once(self) -> bool:
        """One pass over the bag; False when stopped by a shutdown. Its progress: rvd.base.progress
        (stderr)."""
        from rvd.base.progress import Progress
        from rvd.recording import read_bag_messages

        rate, offset_ns = self.args.rate, int(round(self.args.start_offset * NS))
        span = bag_span_s(self.args.bag)
        with Progress(
            None if span is None else max(0.0, span - self.args.start_offset),
            'replay',
            's of the bag',
            fmt=lambda v: f'{v:.1f}',
        ) as shown:
            return self._play(read_bag_messages(self.args.bag), rate, offset_ns, shown)

    def _play(self, messages, rate: float, offset_ns: int, shown) -> bool:
        base = t0 = None
        pubs, played = self.pubs, self.played
        for m in messages:
            if base is None:
                base = m.log_time_ns + offset_ns  # the bag starts at its first message, any topic
            if m.log_time_ns < base or m.topic not in pubs:
                continue
            if t0 is None:
                t0 = time.monotonic()
            if not self._sleep_until(t0 + (m.log_time_ns - base) / NS / rate):
                return False
            pubs[m.topic].publish(m.data)
            played[m.topic] += 1
            shown.set((m.log_time_ns - base) / NS, messages=sum(played.values()))
        return True

    def wait_acked(self, timeout_s: float = 5.0) -> None:
        from rclpy.duration import Duration
        from rclpy.qos import ReliabilityPolicy

        for pub in self.pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(Duration(seconds=timeout_s))


def _summary(player: Player, wall: float, passes: int) -> str:
    counts = ', '.join(f'{t} {n}' for t, n in player.played.items())
    return (
        f'played {sum(player.played.values())} messages in {wall:.2f} s '
        f'({passes} full pass(es)): {counts}'
    )


def main(argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    args = parser().parse_args(remove_ros_args(argv)[1:])
    if not args.rate > 0 or args.start_offset < 0 or args.wait_timeout < 0 or args.delay < 0:
        print(
            'bag_player: --rate must be > 0; --start-offset, --wait-timeout, --delay >= 0',
            file=sys.stderr,
        )
        return 2
    try:
        topics = bag_topics(args.bag)
    except (OSError, ValueError) as exc:
        print(f'bag_player: cannot read {args.bag}: {exc}', file=sys.stderr)
        return 1
    if args.topics:
        unknown = [t for t in args.topics if t not in topics]
        if unknown:
            print(
                f'bag_player: not in {args.bag}: {", ".join(unknown)} '
                f'(it has {", ".join(sorted(topics))})',
                file=sys.stderr,
            )
            return 2
        topics = {t: topics[t] for t in dict.fromkeys(args.topics)}
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - rcl rejects the ROS arguments
        print(f'bag_player: cannot start: {exc}', file=sys.stderr)
        return 2
    node = rclpy.create_node('bag_player')
    log = node.get_logger()
    code = 0
    player = None
    t_start = time.monotonic()
    passes = 0
    try:
        player = Player(node, args, topics)
        if args.wait_for_subscribers:
            missing = player.wait_for_subscribers()
            if missing:
                log.warning(
                    f'no subscriber within {args.wait_timeout} s on {", ".join(missing)}; '
                    'playing anyway'
                )
        if args.delay:
            player._sleep_until(time.monotonic() + args.delay)
        log.info(
            f'playing {len(topics)} topics of {args.bag} at rate {args.rate:g}'
            f'{f" from {args.start_offset:g} s" if args.start_offset else ""}'
            f'{" in a loop" if args.loop else ""}'
        )
        t_start = time.monotonic()
        try:
            while rclpy.ok() and player.play_once():
                passes += 1
                if not args.loop:
                    break
        except (OSError, ValueError) as exc:  # a bag damaged past what the reader skips
            print(
                f'bag_player: {args.bag} could not be read to its end: {exc} '
                '(check it: rvd-bag check)',
                file=sys.stderr,
            )
            code = 1
        wall = time.monotonic() - t_start
        if rclpy.ok():
            player.wait_acked()
            log.info(_summary(player, wall, passes))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ImportError as exc:
        print(f'bag_player: cannot load a recorded message type: {exc}', file=sys.stderr)
        code = 1
    finally:
        if player is not None and not rclpy.ok():
            print(
                f'[bag_player] stopped; {_summary(player, time.monotonic() - t_start, passes)}',
                file=sys.stderr,
            )
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
