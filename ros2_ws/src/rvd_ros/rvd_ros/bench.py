"""``bench``: the operator's command line for a run, where no ``ros2`` tools are installed.

    ./scripts/ros2run rvd_ros bench nodes
    ./scripts/ros2run rvd_ros bench handover FROM TO
    ./scripts/ros2run rvd_ros bench enable NODE | disable NODE | reset NODE
    ./scripts/ros2run rvd_ros bench wait-end [--timeout S]
    (options: --name NAME (default rvd_bench), --timeout S (default 20; wait-end: none))

On the run's ROS_DOMAIN_ID (``ros2run`` gives the exported one). ``nodes``: every node of the
graph with its lifecycle state (``~/get_state``, where it has one), the state-changing services it
offers and the plant's phase. ``handover FROM TO``: FROM deactivated, then TO activated (configured
first if unconfigured), through ``~/enable`` where the node has it, else the lifecycle
``~/change_state``: in this order, so that two controllers never answer one step (D74).
``reset``: ``NODE/reset``. ``wait-end``: until the plant's status says the run is over (``phase``
``ending``/``ended``, its ``end_reason``), then the run's exit code as the plant gives it
(rvd.base.exitcodes; 1 if the plant left the graph without saying so).

A node that calls state-changing services is an intruder unless it is in the run's rig
(``graph_guard.rig``: ``demo.sh --rig-node rvd_bench``, D81); ``nodes`` and ``wait-end`` create
no such client. Exit codes: 0 done, 1 a call refused or not answered, 2 usage.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rvd.base import exitcodes
from rvd.wire.codec import decode_diagnostic
from rvd.wire.names import PLANT_STATUS_TOPIC
from std_srvs.srv import SetBool, Trigger

from .interfaces import LOOP_QOS

NODE_NAME = 'rvd_bench'
STATE_SERVICES = ('enable', 'reset', 'change_state')
PLANT = 'plant_sim'
#: The plant's end reasons (its results' ``end_reason``) and the run's exit code for each.
END_CODES = {'completed': exitcodes.OK, 'diverged': exitcodes.DIVERGED,
             'intrusion': exitcodes.INTRUDED, 'no controller': exitcodes.NO_CONTROLLER,
             'controller lost': exitcodes.NO_CONTROLLER, 'interrupted': exitcodes.INTERRUPTED}


def fqn(name: str) -> str:
    return name if name.startswith('/') else '/' + name


class Bench:
    """One short-lived node that looks at the graph and calls the run's services."""

    def __init__(self, name: str, timeout_s: float):
        self.node = rclpy.create_node(name)
        self.timeout_s = timeout_s
        self.plant_status: dict | None = None
        self.node.create_subscription(DiagnosticArray, PLANT_STATUS_TOPIC, self._on_plant_status,
                                      LOOP_QOS, raw=True)

    def _on_plant_status(self, data) -> None:
        try:
            _, name, values = decode_diagnostic(data)
        except ValueError:
            return
        self.plant_status = dict(values, name=name)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def call(self, srv_type, service: str, request):
        """The response, or None (no such service, or no answer within the timeout)."""
        client = self.node.create_client(srv_type, service)
        if not client.wait_for_service(timeout_sec=self.timeout_s):
            print(f'bench: no service {service} within {self.timeout_s:g} s', file=sys.stderr)
            return None
        future = client.call_async(request)
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=self.timeout_s)
        if not future.done():
            print(f'bench: {service} did not answer within {self.timeout_s:g} s', file=sys.stderr)
            return None
        return future.result()

    def services_of(self, node: str) -> set:
        """The short names (``enable``, ``get_state``, ...) of the services ``node`` offers."""
        name = fqn(node)
        ns, _, base = name.rpartition('/')
        try:
            found = self.node.get_service_names_and_types_by_node(base, ns or '/')
        except Exception:  # noqa: BLE001 (a node that left the graph meanwhile)
            return set()
        return {s.rsplit('/', 1)[-1] for s, _ in found if s.startswith(name + '/')}

    def nodes(self) -> list[str]:
        own = self.node.get_fully_qualified_name()
        found = self.node.get_node_names_and_namespaces()
        return sorted(n for n in (f"{ns.rstrip('/')}/{nm}" for nm, ns in found) if n != own)

    # --- the commands ------------------------------------------------------------------------
    def lifecycle_state(self, node: str) -> str:
        resp = self.call(GetState, f'{fqn(node)}/get_state', GetState.Request())
        return resp.current_state.label if resp is not None else '?'

    def set_enabled(self, node: str, on: bool) -> bool:
        node = fqn(node)
        have = self.services_of(node)
        if 'enable' in have or 'change_state' not in have:
            resp = self.call(SetBool, f'{node}/enable', SetBool.Request(data=on))
            ok = resp is not None and resp.success
            print(f'{node}/enable {str(on).lower()}: '
                  + (f"{'done' if ok else 'REFUSED'} ({resp.message})" if resp else 'no answer'))
            return ok
        steps = ['deactivate']
        if on:
            fresh = self.lifecycle_state(node) == 'unconfigured'
            steps = ['configure', 'activate'] if fresh else ['activate']
        for label in steps:
            req = ChangeState.Request()
            req.transition = Transition(label=label)
            resp = self.call(ChangeState, f'{node}/change_state', req)
            ok = resp is not None and resp.success
            said = 'done' if ok else 'REFUSED' if resp else 'no answer'
            print(f'{node}/change_state {label}: {said}')
            if not ok:
                return False
        return True

    def reset(self, node: str) -> bool:
        resp = self.call(Trigger, f'{fqn(node)}/reset', Trigger.Request())
        ok = resp is not None and resp.success
        said = f"{'done' if ok else 'REFUSED'} ({resp.message})" if resp else 'no answer'
        print(f'{fqn(node)}/reset: {said}')
        return ok

    def missing(self) -> list[str]:
        """The nodes of the run (the plant status's ``run_nodes``) the graph does not show yet."""
        want = [n for n in (self.plant_status or {}).get('run_nodes', '').split(',') if n]
        have = set(self.nodes())
        return [fqn(n) for n in want if fqn(n) not in have]

    def settle(self, quiet_s: float = 1.0) -> None:
        """Spin until a plant status was heard, every node of the run it names is in the graph and
        the graph's nodes have not changed for ``quiet_s``; at most the bench's timeout."""
        start = last_change = time.monotonic()
        seen = None
        while time.monotonic() - start < self.timeout_s:
            self.spin_for(0.1)
            now = self.nodes()
            if now != seen:
                seen, last_change = now, time.monotonic()
            elif (time.monotonic() - last_change >= quiet_s and self.plant_status is not None
                  and not self.missing()):
                return

    def show(self) -> None:
        self.settle()               # the graph, and a plant status
        rows = []
        for n in self.nodes():
            have = self.services_of(n)
            state = self.lifecycle_state(n) if 'get_state' in have else '-'
            rows.append((n, state, ','.join(s for s in STATE_SERVICES if s in have) or '-'))
        width = max([len(r[0]) for r in rows] + [4])
        print(f"{'node':<{width}}  {'lifecycle':<12}  state-changing services")
        for n, state, services in rows:
            print(f'{n:<{width}}  {state:<12}  {services}')
        st = self.plant_status
        if st is not None:
            print(f"plant: phase {st.get('phase', '?')}, step {st.get('step', '?')}, "
                  f"t = {st.get('t_s', '?')} s, commanded by {st.get('commanded_by') or '-'}, "
                  f"hand-overs {st.get('handovers', '0')}"
                  + (f", end reason {st['end_reason']}" if st.get('end_reason') else ''))
        else:
            print('plant: no status heard (no run on this ROS_DOMAIN_ID?)')
        late = self.missing()
        if late:
            print(f"not in the graph after {self.timeout_s:g} s: {', '.join(late)}")

    def wait_end(self, timeout_s: float | None) -> int:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        seen_plant = False
        last_look = 0.0
        while deadline is None or time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.1)
            st = self.plant_status
            if st is not None and st.get('phase') in ('ending', 'ended'):
                reason = st.get('end_reason', '') or '?'
                code = END_CODES.get(reason, exitcodes.FAILURE)
                if code == exitcodes.OK and st.get('altered'):
                    code = exitcodes.ALTERED
                print(f"the run ended: {reason} at step {st.get('step', '?')} "
                      f"(t = {st.get('t_s', '?')} s)"
                      + (f"; altered: {st['altered']}" if st.get('altered') else '')
                      + f'; exit {code} ({exitcodes.NAMES.get(code, "?")})', flush=True)
                return code
            if time.monotonic() - last_look > 0.5:
                last_look = time.monotonic()
                here = any(n.rsplit('/', 1)[-1] == PLANT for n in self.nodes())
                if seen_plant and not here:
                    print('bench: the plant left the graph without an end status', file=sys.stderr)
                    return exitcodes.FAILURE
                seen_plant = seen_plant or here
        print(f'bench: the run did not end within {timeout_s:g} s', file=sys.stderr)
        return exitcodes.FAILURE


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)     # before or after the command
    common.add_argument('--name', default=argparse.SUPPRESS,
                        help=f'this node\'s name (default {NODE_NAME}; list it in the run\'s rig: '
                        'demo.sh --rig-node NAME)')
    common.add_argument('--timeout', type=float, default=argparse.SUPPRESS,
                        help='wall s to wait for a service or an answer (default 20); '
                        'wait-end: for the end (default: no limit)')
    p = argparse.ArgumentParser(prog='bench', description=__doc__.splitlines()[0],
                                parents=[common],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='\n'.join(__doc__.splitlines()[2:]))
    p.set_defaults(name=NODE_NAME, timeout=None)
    sub = p.add_subparsers(dest='command', required=True)
    sub.add_parser('nodes', parents=[common],
                   help='the nodes, their lifecycle states and services, the plant')
    h = sub.add_parser('handover', parents=[common], help='deactivate FROM, then activate TO')
    h.add_argument('source', metavar='FROM')
    h.add_argument('target', metavar='TO')
    for name in ('enable', 'disable', 'reset'):
        one = sub.add_parser(name, parents=[common], help=f'{name} NODE')
        one.add_argument('node', metavar='NODE')
    sub.add_parser('wait-end', parents=[common],
                   help='wait for the end of the run; exit with the run\'s code')
    return p


def main(argv=None) -> int:
    argv = rclpy.utilities.remove_ros_args(sys.argv if argv is None else ['bench', *argv])[1:]
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return exitcodes.USAGE if exc.code else exitcodes.OK
    if args.timeout is not None and not args.timeout > 0:
        print(f'bench: --timeout must be > 0, not {args.timeout}', file=sys.stderr)
        return exitcodes.USAGE
    rclpy.init()
    try:
        bench = Bench(args.name, args.timeout or 20.0)
    except Exception as exc:  # noqa: BLE001 (an invalid node name: one line)
        print(f'bench: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return exitcodes.USAGE
    try:
        if args.command == 'nodes':
            bench.show()
            return exitcodes.OK
        if args.command == 'wait-end':
            return bench.wait_end(args.timeout)
        if args.command == 'reset':
            ok = bench.reset(args.node)
        elif args.command in ('enable', 'disable'):
            ok = bench.set_enabled(args.node, args.command == 'enable')
        else:
            ok = bench.set_enabled(args.source, False) and bench.set_enabled(args.target, True)
        return exitcodes.OK if ok else exitcodes.FAILURE
    except KeyboardInterrupt:
        return exitcodes.INTERRUPTED
    finally:
        bench.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
