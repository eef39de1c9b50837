"""Executable ``run_reset``: announce a new run to running nodes through their ``~/reset``.

    run_reset SERVICE [SERVICE ...] [--timeout S] [--ros-args ...]

Calls each ``std_srvs/Trigger`` service (e.g. ``/adaptive_controller/reset``) once, in order,
waiting up to ``--timeout`` wall seconds (default 30) for it to appear, as node ``rvd_mc_lane``:
``rvd-mc run --engine dds --controller external`` runs it before each run against a controller
that stays up (docs/campaigns.md). A node that holds this client must be in ``graph_guard.rig``
of the node it calls (docs/authority.md). Exit codes: 0 every call succeeded, 1 a call failed or
was refused, 2 bad arguments, 3 a service did not appear in time (the node offers no ``~/reset``).
"""
from __future__ import annotations

import argparse
import sys
import time

NODE = 'rvd_mc_lane'


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='run_reset', description=__doc__.splitlines()[0])
    p.add_argument('services', nargs='+', metavar='SERVICE')
    p.add_argument('--timeout', type=float, default=30.0, metavar='S')
    return p


def main(argv=None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args
    from std_srvs.srv import Trigger

    argv = list(sys.argv if argv is None else argv)
    args = parser().parse_args(remove_ros_args(argv)[1:])
    if not args.timeout > 0:
        print('run_reset: --timeout must be > 0', file=sys.stderr)
        return 2
    rclpy.init(args=argv)
    node = rclpy.create_node(NODE)
    code = 0
    try:
        for name in args.services:
            client = node.create_client(Trigger, name)
            if not client.wait_for_service(timeout_sec=args.timeout):
                print(f'run_reset: {name}: no such service after {args.timeout:g} s',
                      file=sys.stderr)
                return 3
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + args.timeout
            while not future.done() and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
            reply = future.result() if future.done() else None
            if reply is None or not reply.success:
                why = 'no answer' if reply is None else f'refused: {reply.message}'
                print(f'run_reset: {name}: {why}', file=sys.stderr)
                code = 1
            node.destroy_client(client)
    except KeyboardInterrupt:
        code = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
