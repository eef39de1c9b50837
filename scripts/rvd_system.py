"""Build the ROS 2 workspace and run plant, estimator and controller as separate processes.

Plain Python (no rclpy here): each node is started as ``ros2 run rvd_ros <node>``
would start it, i.e. the executable ``<install>/rvd_ros/lib/rvd_ros/<node>`` with
``--ros-args --params-file <out>/params.yaml`` (plus ``-p use_sim_time:=true``
for the estimator and controller), in an environment like the one
``source install/setup.bash`` gives, on a private ROS_DOMAIN_ID with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. The plant ends the run; the others are
then stopped with SIGINT (SIGTERM, SIGKILL if they do not exit). Metrics come
from the plant's results file with :mod:`rvd.metrics`, as in ``rvd-sim``.
With recording (the command line's default; ``--no-record`` skips it) ``bag_recorder`` runs
too, and the output directory is also the rosbag2 bag: by default composed into the plant's
process (``compose plant_sim bag_recorder``, see rvd_ros/compose.py: the cheaper placement on
this machine), or as a process of its own (``--recorder standalone``), started first and
stopped last.

Used by ``scripts/run_system.py`` (``scripts/demo.sh``), ``scripts/bench_dds.py``
and ``tests/test_ros_nodes.py``.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'rvd_ros'
NODES = ('state_estimator', 'adaptive_controller', 'plant_sim')   # start order; the plant last
SIM_TIME_NODES = ('state_estimator', 'adaptive_controller')
RECORDER = 'bag_recorder'        # standalone: started first when recording, stopped after the loop nodes
COMPOSE = 'compose'              # several nodes in one process (rvd_ros/compose.py)
EXECUTABLES = NODES + (RECORDER, 'bag_player', COMPOSE)
RECORDER_PLACEMENTS = ('composed', 'standalone')   # bag_recorder in the plant's process, or in its own
RECORDER_TOPICS = ('/clock', '/rvd/target/odom', '/rvd/relative/truth', '/rvd/relative/estimate', '/rvd/wrench_cmd',
                   '/rvd/controller/status')     # bag_recorder's default `topics` (rvd_ros.params.RECORDED_TOPICS)
STOP_GRACE_S = (5.0, 2.0)        # wait after SIGINT, then after SIGTERM, before SIGKILL
PD_PACKAGE = 'rvd_example_pd'    # the example third-party controller, built with the workspace
PD_NODE = 'pd_controller'
PACKAGES = (PACKAGE, PD_PACKAGE)
NODE_PACKAGE = {PD_NODE: PD_PACKAGE}
#: --controller values besides the variants of adaptive_controller (full, robust, nn, nominal)
OTHER_CONTROLLERS = ('pd', 'external')
EXTERNAL_STARTUP_TIMEOUT_S = 600.0   # --controller external: how long the plant waits for a controller


class RunError(RuntimeError):
    """The workspace did not build, a node failed, or the run timed out."""


# --- the workspace ----------------------------------------------------------------------

@dataclass
class Workspace:
    """A colcon workspace: sources, and where build, install and log go."""
    src: Path = ROOT / 'ros2_ws' / 'src'
    build_base: Path = ROOT / 'ros2_ws' / 'build'
    install: Path = ROOT / 'ros2_ws' / 'install'
    log_base: Path = ROOT / 'ros2_ws' / 'log'

    @classmethod
    def under(cls, base: Path, src: Path | None = None) -> 'Workspace':
        """Build, install and log below ``base`` (e.g. a temporary directory)."""
        base = Path(base)
        return cls(src=Path(src) if src else cls.src, build_base=base / 'build', install=base / 'install',
                   log_base=base / 'log')

    @property
    def prefix(self) -> Path:
        """The package's install prefix (colcon's isolated layout)."""
        return self.install / PACKAGE

    @property
    def stamp(self) -> Path:
        return self.install / f'.{PACKAGE}_built'

    def executable(self, node: str) -> Path:
        pkg = NODE_PACKAGE.get(node, PACKAGE)
        return self.install / pkg / 'lib' / pkg / node

    def share(self, *parts) -> Path:
        return self.prefix.joinpath('share', PACKAGE, *parts)

    def needs_build(self) -> bool:
        """True when install/ lacks an executable or a source file is newer than the last build."""
        if not self.stamp.exists() or not all(self.executable(n).exists() for n in EXECUTABLES + (PD_NODE,)):
            return True
        built = self.stamp.stat().st_mtime
        for p in (f for pkg in PACKAGES for f in (self.src / pkg).rglob('*')):
            if p.is_file() and '__pycache__' not in p.parts and p.stat().st_mtime > built:
                return True
        return False

    def build(self, quiet: bool = True) -> None:
        """``colcon build --packages-up-to rvd_ros rvd_example_pd`` into this workspace's build/install/log."""
        colcon = Path(sys.executable).with_name('colcon')
        cmd = [str(colcon) if colcon.exists() else 'colcon', '--log-base', str(self.log_base), 'build',
               '--base-paths', str(self.src), '--build-base', str(self.build_base),
               '--install-base', str(self.install), '--packages-up-to', *PACKAGES]
        t0 = time.time()
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=quiet, text=True)
        if proc.returncode != 0:
            tail = (proc.stdout or '')[-3000:] + (proc.stderr or '')[-3000:]
            raise RunError(f'colcon build failed ({" ".join(cmd)}):\n{tail}')
        self.stamp.parent.mkdir(parents=True, exist_ok=True)
        self.stamp.write_text(f'{t0}\n')
        os.utime(self.stamp, (t0, t0))   # sources edited during the build stay "newer"

    def ensure_built(self, log=print) -> None:
        if self.needs_build():
            log(f'[run_system] building {PACKAGE} with colcon into {self.install}')
            self.build()

    def environment(self, domain_id: int, base: dict | None = None) -> dict:
        """The child environment: ``source install/setup.bash`` plus the DDS settings."""
        env = dict(os.environ if base is None else base)
        prefixes = [self.install / pkg for pkg in PACKAGES]
        site = [str(s[-1]) for s in (sorted(pre.glob('lib/python3*/site-packages')) for pre in prefixes) if s]
        if site:
            env['PYTHONPATH'] = os.pathsep.join(site + [p for p in [env.get('PYTHONPATH')] if p])
        venv = Path(sys.prefix)
        ament = [str(pre) for pre in prefixes] + ([str(venv)] if (venv / 'share' / 'ament_index').exists() else [])
        ament += [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p and p not in ament]
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(ament)
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        profile = self.share('config', 'fastdds_discovery.xml')
        if profile.exists():
            env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(profile))
        env['PYTHONUNBUFFERED'] = '1'
        return env


def default_domain_id() -> int:
    """ROS_DOMAIN_ID of the environment if set (scripts/_env.sh sets a private one), else 100..199 by pid."""
    env = os.environ.get('ROS_DOMAIN_ID')
    return int(env) if env else 100 + os.getpid() % 100


# --- processes ------------------------------------------------------------------------------

def _die_with_parent() -> None:
    """preexec: SIGTERM to the child if the launcher dies without cleaning up (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def node_command(ws: Workspace, node: str, params_file: Path, extra=(), args=()) -> list[str]:
    """The command line of one node, as ``ros2 run <package> <node> [args] --ros-args ...`` (+ ``extra`` ROS args)."""
    cmd = [str(ws.executable(node)), *args, '--ros-args', '--params-file', str(params_file)]
    if node in SIM_TIME_NODES or node == PD_NODE:
        cmd += ['-p', 'use_sim_time:=true']
    return cmd + list(extra)


def start_node(ws: Workspace, node: str, params_file: Path, env: dict, log_dir: Path, extra=(),
               log_name: str | None = None, args=()) -> subprocess.Popen:
    """Start one node in its own session (Ctrl-C on the terminal reaches only the launcher)."""
    log_dir.mkdir(parents=True, exist_ok=True)
    with open(log_dir / f'{log_name or node}.log', 'wb') as out:
        return subprocess.Popen(node_command(ws, node, params_file, extra, args), env=env, stdin=subprocess.DEVNULL,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=_die_with_parent)


def stop_processes(procs: dict[str, subprocess.Popen], grace=STOP_GRACE_S) -> dict[str, int]:
    """SIGINT to every live process, wait; then SIGTERM, wait; then SIGKILL. Returns exit codes."""
    for sig, wait_s in ((signal.SIGINT, grace[0]), (signal.SIGTERM, grace[1]), (signal.SIGKILL, 5.0)):
        live = [p for p in procs.values() if p.poll() is None]
        if not live:
            break
        for p in live:
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        for p in live:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    return {n: p.wait() for n, p in procs.items()}


# --- one run ----------------------------------------------------------------------------------

@dataclass
class RunOutcome:
    """What a run left: results (the plant's npz as a dict), metrics, exit codes, paths."""
    out_dir: Path
    results: dict | None
    metrics: dict | None
    exit_codes: dict
    pids: dict
    interrupted: bool = False
    label: str = ''
    logs: dict = field(default_factory=dict)
    bag: Path | None = None          # the bag directory (= out_dir) when recorded


def write_params(cfg, out_dir: Path, plant: dict, recorder: dict | None = None, nodes: dict | None = None) -> Path:
    """``<out>/params.yaml``: the scenario under ``/**`` and the node sections."""
    sys.path.insert(0, str(ROOT / 'ros2_ws' / 'src' / PACKAGE))
    try:
        from rvd_ros.params import params_file_text  # noqa: E402 (ROS-free at import)
    finally:
        sys.path.pop(0)
    path = out_dir / 'params.yaml'
    path.write_text(params_file_text(cfg, {'plant_sim': plant, RECORDER: recorder or {}, **(nodes or {})}))
    return path


def load_results(path: Path) -> dict:
    with np.load(path) as d:
        return {k: (d[k].item() if d[k].shape == () else d[k]) for k in d.files}


def controller_setup(cfg, controller: str, plant: dict, estimator_params: dict | None = None,
                     controller_params: dict | None = None) -> tuple[list[str], dict]:
    """(loop nodes to start, node sections) for ``controller`` = 'adaptive', 'pd' or 'external'.

    Completes ``plant`` (unless given there): ``command_lag_s`` = the estimator's ``delay_s``
    (lockstep needs it), and for ``external`` a long ``startup_timeout_s``. The controller's
    ``guard.max_age_s`` is raised above the delay when needed.
    """
    from rvd.safety import GuardConfig

    if controller not in ('adaptive',) + OTHER_CONTROLLERS:
        raise RunError(f'unknown controller {controller!r}: adaptive, pd or external')
    est = {k if k.startswith(('estimator.', 'qos_overrides.')) else f'estimator.{k}': v
           for k, v in (estimator_params or {}).items()}
    ctl = dict(controller_params or {})
    delay = float(est.get('estimator.delay_s', 0.0))
    if delay > 0:
        plant.setdefault('command_lag_s', delay)
        ctl.setdefault('guard.max_age_s', max(GuardConfig().max_age_s, delay + 2 * cfg.timing.control_period_s))
    if controller == 'external':
        plant.setdefault('startup_timeout_s', EXTERNAL_STARTUP_TIMEOUT_S)
    nodes = ['state_estimator', {'adaptive': 'adaptive_controller', 'pd': PD_NODE}.get(controller), 'plant_sim']
    return [n for n in nodes if n], {'state_estimator': est, 'adaptive_controller': ctl}


def run_system(cfg, *, mode: str = 'lockstep', speed_factor: float = 1.0, out_dir: Path | None = None,
               domain_id: int | None = None, ws: Workspace | None = None, timeout_s: float | None = None,
               plant_params: dict | None = None, log=print, on_started=None, record: bool = False,
               recorder_params: dict | None = None, launch_command: str = '', controller: str = 'adaptive',
               estimator_params: dict | None = None, controller_params: dict | None = None,
               pd_params_file: Path | None = None, recorder_placement: str = 'composed') -> RunOutcome:
    """Run the scenario ``cfg`` (rvd.config.ScenarioConfig) over DDS to its end; returns the outcome.

    ``controller``: ``adaptive`` (adaptive_controller, variant ``cfg.controller.variant``), ``pd``
    (rvd_example_pd's pd_controller with ``pd_params_file``, default its installed config/pd.yaml)
    or ``external`` (no controller started: the plant waits for any node publishing
    /rvd/wrench_cmd on the domain). ``estimator_params`` (``delay_s``, ``position_noise_m``, ...,
    ``qos_overrides...``) go to state_estimator, ``controller_params`` (``guard.max_age_s``, ...) to
    adaptive_controller (see :func:`controller_setup`).

    ``record``: also run ``bag_recorder``, writing the bag into ``out_dir`` itself
    (``<out_dir>/<name>_0.mcap`` and ``metadata.yaml`` beside the run's files), with the plant
    waiting for it (``wait_for_subscribers: 1``) so the bag holds the whole run.
    ``recorder_placement``: ``composed`` (default) runs it in the plant's process
    (``compose plant_sim bag_recorder``; it closes the bag when the plant ends; its log lines
    are in plant_sim.log; ``exit_codes`` has no entry of its own), ``standalone`` as a process
    of its own, started first and stopped last; a standalone recorder that dies does not stop
    the run (its bag then needs ``rvd-bag repair``).
    ``on_started(procs)`` is called once all processes are started. KeyboardInterrupt
    (Ctrl-C, or SIGTERM mapped to it by :func:`main`) stops the nodes cleanly and
    returns with ``interrupted=True``. Raises RunError if a node fails.
    """
    from rvd.metrics import compute_metrics

    if recorder_placement not in RECORDER_PLACEMENTS:
        raise RunError(f'recorder placement {recorder_placement!r}: composed or standalone')
    composed = record and recorder_placement == 'composed'
    ws = ws or Workspace()
    ws.ensure_built(log)
    out_dir = Path(out_dir or ROOT / 'runs' / datetime.now().strftime('%Y%m%d-%H%M%S'))
    if record and out_dir.is_dir() and ((out_dir / 'metadata.yaml').exists() or any(out_dir.glob('*.mcap'))):
        raise RunError(f'{out_dir} already holds a bag: choose another --out or --bag-name')
    out_dir.mkdir(parents=True, exist_ok=True)
    results_path = out_dir / 'plant_results.npz'
    results_path.unlink(missing_ok=True)
    plant = {'mode': mode, 'speed_factor': float(speed_factor), 'results_path': str(results_path)}
    recorder = None
    if record:
        plant['wait_for_subscribers'] = 1
        recorder = {'output_dir': str(out_dir.resolve().parent), 'bag_name': out_dir.resolve().name,
                    'launch_command': launch_command}
        if controller != 'adaptive':    # no controller status to wait for (recorded all the same if published)
            recorder['topics'] = [t for t in RECORDER_TOPICS if t != '/rvd/controller/status']
        if controller == 'external':    # hold truth (and so the plant) until the controller's wrench is heard
            recorder['last_topics_timeout_s'] = EXTERNAL_STARTUP_TIMEOUT_S
        recorder.update(recorder_params or {})
    plant.update(plant_params or {})
    loop_nodes, sections = controller_setup(cfg, controller, plant, estimator_params, controller_params)
    params = write_params(cfg, out_dir, plant, recorder, sections)
    pd_params = Path(pd_params_file) if pd_params_file else ws.install.joinpath(PD_PACKAGE, 'share', PD_PACKAGE,
                                                                                 'config', 'pd.yaml')
    domain_id = default_domain_id() if domain_id is None else int(domain_id)
    env = ws.environment(domain_id)
    label = {'pd': 'rvd_example_pd PD', 'external': 'external controller'}.get(
        controller, f'{cfg.controller.variant}, gains ({cfg.controller.gains})')
    log(f'[run_system] {label}, {mode}, {cfg.timing.duration_s:g} s on ROS_DOMAIN_ID={domain_id}; '
        f'output in {out_dir}{f" (recorded, recorder {recorder_placement})" if record else ""}')
    procs: dict[str, subprocess.Popen] = {}
    interrupted = False
    failure = None
    recorder_died = False
    t0 = time.monotonic()
    try:
        if record and not composed:
            procs[RECORDER] = start_node(ws, RECORDER, params, env, out_dir / 'logs')
        for node in loop_nodes:
            if node == 'plant_sim' and composed:
                procs[node] = start_node(ws, COMPOSE, params, env, out_dir / 'logs', args=('plant_sim', RECORDER),
                                         log_name=node)
                continue
            procs[node] = start_node(ws, node, pd_params if node == PD_NODE else params, env, out_dir / 'logs')
        if controller == 'external':
            log(f'[run_system] no controller started: the plant waits up to {plant["startup_timeout_s"]:g} s for '
                f'any node publishing /rvd/wrench_cmd on ROS_DOMAIN_ID={domain_id}, e.g.:\n  source '
                f'{ws.install}/setup.bash && ROS_DOMAIN_ID={domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE='
                f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]} {ws.executable(PD_NODE)} --ros-args --params-file '
                f'{pd_params} -p use_sim_time:=true')
        pids = {n: p.pid for n, p in procs.items()}
        (out_dir / 'pids.json').write_text(json.dumps(pids) + '\n')
        if on_started:
            on_started(procs)
        while procs['plant_sim'].poll() is None:
            # the plant itself may end between the loop test and here: that is the normal end
            dead = [n for n, p in procs.items() if p.poll() is not None and n not in (RECORDER, 'plant_sim')]
            if RECORDER in procs and procs[RECORDER].poll() is not None and not recorder_died:
                recorder_died = True
                log(f'[run_system] {RECORDER} exited with code {procs[RECORDER].returncode}; the run goes on '
                    f'(finalize the bag with: rvd-bag repair {out_dir})')
            if dead:
                failure = f'{dead[0]} exited with code {procs[dead[0]].returncode} before the plant finished'
                break
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                failure = f'run did not finish within {timeout_s} s'
                break
            time.sleep(0.05)
        else:
            if procs['plant_sim'].returncode != 0:
                failure = f'plant_sim exited with code {procs["plant_sim"].returncode}'
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # a second Ctrl-C (or a SIGTERM) must not cut the cleanup short
        previous = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            codes = stop_processes({n: p for n, p in procs.items() if n != RECORDER})
            if RECORDER in procs:         # last, so that it records the other nodes' final messages
                codes.update(stop_processes({RECORDER: procs[RECORDER]}))
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
    logs = {n: (out_dir / 'logs' / f'{n}.log') for n in procs}
    if failure and not interrupted:
        tails = '\n'.join(f'--- {n}.log\n' + p.read_text(errors='replace')[-1500:] for n, p in logs.items()
                          if p.exists())
        raise RunError(f'{failure}\n{tails}')
    results = load_results(results_path) if results_path.exists() else None
    metrics = None
    if results is not None and results['steps'] > 0:
        metrics = compute_metrics(results['t'], results['x'], results['u'], results['h'])
    return RunOutcome(out_dir=out_dir, results=results, metrics=metrics, exit_codes=codes,
                      pids={n: p.pid for n, p in procs.items()}, interrupted=interrupted, label=label, logs=logs,
                      bag=out_dir if record else None)


def summary_lines(outcome: RunOutcome) -> list[str]:
    """The counters and speed of a run, for the console."""
    r = outcome.results
    if r is None:
        return []
    sim = r['steps'] * r['control_period_s']
    lines = [f"{r['mode']}: {r['steps']} steps ({sim:g} s simulated) in {r['loop_wall_s']:.2f} s wall "
             f"({sim / r['loop_wall_s']:.1f}x real time); timeouts {r['timeouts']}, late {r['late_commands']}, "
             f"stale {r['stale_commands']}, rejected {r['rejected_commands']}; watchdog "
             f"{r.get('watchdog_trips', 0)} trips ({r.get('watchdog_steps', 0)} zero-wrench steps)"]
    if r['mode'] == 'realtime' and 'jitter_rms_s' in r:
        lines.append(f"timer period jitter rms {r['jitter_rms_s'] * 1e3:.2f} ms, max {r['jitter_max_s'] * 1e3:.2f} ms; "
                     f"overruns {r['overruns']}")
    cyc = r['cycle_s'][r['cycle_s'] >= 0] * 1e3
    if cyc.size:
        lines.append(f'cycle (state published -> wrench back) median {np.median(cyc):.2f} ms, '
                     f'p99 {np.percentile(cyc, 99):.2f} ms')
    return lines


# --- command line -------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    from rvd.cli.sim import add_scenario_args

    p = argparse.ArgumentParser(prog='run_system.py', description='Run plant, estimator and adaptive '
                                'controller as ROS 2 processes and print the metrics table of rvd-sim.')
    add_scenario_args(p)
    for a in p._actions:          # --controller: the variants, and the controllers of other packages
        if a.dest == 'controller':
            a.choices = tuple(a.choices) + OTHER_CONTROLLERS
            a.help = ('full | robust | nn | nominal: adaptive_controller with that variant; pd: the example '
                      'rvd_example_pd controller; external: start no controller and wait for any node '
                      'publishing /rvd/wrench_cmd on the domain')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep', help='plant time discipline')
    p.add_argument('--estimator', action='append', default=[], metavar='NAME=VALUE',
                   help='state_estimator error model (rvd.estimation.EstimatorConfig), repeatable: e.g. '
                        'delay_s=0.3, position_noise_m=0.01, dropout_probability=0.2, position_bias_m=[0.1,0,0]')
    p.add_argument('--estimate-qos', choices=('reliable', 'best_effort'),
                   help='reliability of /rvd/relative/estimate (estimator publisher and controller subscription)')
    p.add_argument('--watchdog-periods', type=int, help='plant: zero wrench after this many periods without command')
    p.add_argument('--startup-timeout', type=float, help='plant: wall s to wait for the loop to close '
                   f'(default 60, {EXTERNAL_STARTUP_TIMEOUT_S:g} with --controller external)')
    p.add_argument('--pd-params', type=Path, help='--controller pd: parameter file of pd_controller '
                   '(default: its installed config/pd.yaml)')
    p.add_argument('--speed-factor', type=float, default=1.0, help='realtime: simulated s per wall s')
    p.add_argument('--lockstep-timeout', type=float, help='lockstep: wall s to wait for each wrench')
    p.add_argument('--timeout-policy', choices=('hold_last', 'zero'), help='lockstep: wrench after a timeout')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 100 + pid %% 100)')
    p.add_argument('--out', type=Path, help='output directory, also the bag (default runs/<timestamp>)')
    p.add_argument('--no-record', action='store_true', help='do not run bag_recorder')
    p.add_argument('--recorder', choices=RECORDER_PLACEMENTS, default='composed',
                   help='bag_recorder in the plant\'s process (composed, the default: cheaper for the loop) '
                        'or in a process of its own (standalone)')
    p.add_argument('--bag-name', help='name of the run and its bag: the run goes to <--out or runs>/NAME/')
    p.add_argument('--timeout', type=float, help='give up after this many wall-clock seconds')
    p.add_argument('--workspace-base', type=Path,
                   help='colcon build/install/log below this directory instead of ros2_ws/')
    return p


def parse_assignments(items) -> dict:
    """``['delay_s=0.3', 'position_bias_m=[0.1, 0, 0]']`` -> ``{'delay_s': 0.3, 'position_bias_m': [0.1, 0, 0]}``.

    Names must be fields of rvd.estimation.EstimatorConfig; values are read as YAML.
    """
    import yaml
    from dataclasses import fields

    from rvd.estimation import EstimatorConfig

    known = [f.name for f in fields(EstimatorConfig)]
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        name = name.strip().removeprefix('estimator.')
        if not sep or name not in known:
            raise ValueError(f'{item!r}: expected NAME=VALUE with NAME one of {", ".join(known)}')
        out[name] = yaml.safe_load(value)
    return out


def _sigterm_as_interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    from rvd.cli.sim import scenario_from_args
    from rvd.config import ConfigError
    from rvd.metrics import format_table

    args = build_parser().parse_args(argv)
    controller = args.controller if args.controller in OTHER_CONTROLLERS else 'adaptive'
    if controller != 'adaptive':
        args.controller = None          # the scenario's variant is irrelevant then
    try:
        estimator = parse_assignments(args.estimator)
    except ValueError as exc:
        print(f'run_system: --estimator: {exc}', file=sys.stderr)
        return 2
    try:
        cfg = scenario_from_args(args)
    except ConfigError as exc:
        print(f'run_system: invalid configuration: {exc}', file=sys.stderr)
        return 2
    if args.speed_factor <= 0:
        print('run_system: --speed-factor must be > 0', file=sys.stderr)
        return 2
    plant = {}
    if args.lockstep_timeout is not None:
        plant['lockstep_timeout_s'] = args.lockstep_timeout
    if args.timeout_policy:
        plant['timeout_policy'] = args.timeout_policy
    if args.watchdog_periods is not None:
        plant['watchdog_periods'] = args.watchdog_periods
    if args.startup_timeout is not None:
        plant['startup_timeout_s'] = args.startup_timeout
    controller_params = {}
    if args.estimate_qos:
        estimator['qos_overrides./rvd/relative/estimate.publisher.reliability'] = args.estimate_qos
        controller_params['qos_overrides./rvd/relative/estimate.subscription.reliability'] = args.estimate_qos
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    ws = Workspace.under(args.workspace_base) if args.workspace_base else Workspace()
    out = (args.out or ROOT / 'runs') / args.bag_name if args.bag_name else args.out
    command = ' '.join(shlex.quote(a) for a in [sys.argv[0]] + list(sys.argv[1:] if argv is None else argv))
    try:
        outcome = run_system(cfg, mode=args.mode, speed_factor=args.speed_factor, out_dir=out,
                             domain_id=args.domain_id, ws=ws, timeout_s=args.timeout, plant_params=plant,
                             log=log, record=not args.no_record, launch_command=command, controller=controller,
                             estimator_params=estimator, controller_params=controller_params,
                             pd_params_file=args.pd_params, recorder_placement=args.recorder)
    except KeyboardInterrupt:      # during the build
        return 0
    except RunError as exc:
        print(f'run_system: {exc}', file=sys.stderr)
        return 1
    if outcome.interrupted:
        r = outcome.results
        done = f" at t = {r['steps'] * r['control_period_s']:g} s" if r else ''
        loop = {n: c for n, c in outcome.exit_codes.items() if n != RECORDER}
        rec = (f'; {RECORDER} exit code {outcome.exit_codes.get(RECORDER, "(composed with plant_sim)")}, '
               f'bag {outcome.bag}' if outcome.bag else '')
        log(f'[run_system] interrupted{done}; all nodes stopped (exit codes {loop}){rec}')
        return 0
    if outcome.metrics is None:
        print('run_system: the plant wrote no results', file=sys.stderr)
        return 1
    print(format_table({outcome.label: outcome.metrics}))
    for line in summary_lines(outcome):
        log(f'[run_system] {line}')
    (outcome.out_dir / 'metrics.json').write_text(json.dumps(outcome.metrics, indent=2) + '\n')
    if outcome.bag:
        log(f'[run_system] bag: {outcome.bag}  (rvd-bag info / rvd-report / rvd-replay {outcome.bag})')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(outcome.metrics, indent=2) + '\n')
    bad = {n: c for n, c in outcome.exit_codes.items() if c != 0}
    if bad:
        print(f'run_system: nodes exited with {bad}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
