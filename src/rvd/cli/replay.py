"""``rvd-replay``: re-run the controller on a recorded bag, or republish the bag onto DDS.

    rvd-replay BAG --rerun-controller [--controller VARIANT] [--config FILE] [--node NAME ...]
                   [--results FILE | --no-results] [--json PATH] [--tolerance X] [--allow-damaged]
    rvd-replay BAG [--rate R] [--start-offset S] [--topics T [T ...]] [--loop] [--allow-damaged]

Either way the bag is checked first (``rvd-bag check``): a damaged bag stops with one line and
exit code 1 unless ``--allow-damaged`` is given (then a warning, and what is skipped is
counted). Recorded messages that cannot be used are skipped and counted, with the reason the
node's own decoder gives (rvd.wire.codec).

``--rerun-controller`` (offline, no ROS): the recorded ``/rvd/relative/estimate`` messages, in the
order they were received and admitted by the live controller's rules, each with the
``/rvd/target/odom`` of its own stamp (the controller's pairing), go through a fresh controller
(``make_controller(cfg, variant)``, ``compute(t, x, target)`` with t = stamp seconds); its wrench
is compared with the
recorded ``/rvd/wrench_cmd`` of the same stamp, for the stamps flown by the node(s) the law
stands for (``--node``; default: the nodes whose step statuses are the adaptive controller's).
Who flew each stamp comes from the plant's results beside the bag (``commanded_by``,
docs/authority.md) or, without them, from the bag's step statuses; the stamps other controllers
flew are counted by node, not compared (D80). Prints the largest absolute difference per axis,
the steps compared and a verdict: PASS (exit 0) every compared step within ``--tolerance``
(default 1e-9 N, N m); FAIL (exit 1) one beyond it; CANNOT TELL (exit 7) no step flown by the
law's nodes, or a stamp whose commander is unknown or disputed. The scenario is the bag's
``scenario`` record unless ``--config`` names a file; ``--controller`` overrides its variant.

Without ``--rerun-controller`` the bag is republished by the ROS package's ``bag_player``
executable (needs the built workspace ``ros2_ws``), which this command execs with the remaining
arguments. It is looked up as ``$RVD_BAG_PLAYER``, then ``<prefix>/lib/rvd_ros/bag_player`` for
each ``$AMENT_PREFIX_PATH`` entry, then in ``<ws>/install/rvd_ros`` (or a merged
``<ws>/install``) with ``<ws>`` = ``$RVD_ROS2_WS`` or the repository's ``ros2_ws``.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

from rvd.base import exitcodes
from rvd.cli.bag import open_checked, print_skipped
from rvd.cli.helptext import plain
from rvd.params.guard import GuardConfig
from rvd.params.nodes import load_scenario_checked
from rvd.params.scenario import VARIANTS, ConfigError
from rvd.recording.losses import Losses
from rvd.recording.runs import WRENCH_AXES, bag_scenario, read_stamped
from rvd.sim.pairing import Pairing
from rvd.sim.safety import EstimateAdmission
from rvd.wire.codec import decode_odometry
from rvd.wire.fields import relative_state_from_fields, target_from_fields
from rvd.wire.names import ESTIMATE_TOPIC, STATUS_TOPIC, TARGET_TOPIC, WRENCH_TOPIC, ns_to_seconds, seconds_to_ns

PACKAGE = "rvd_ros"
PLAYER = "bag_player"
REPO_ROOT = Path(__file__).resolve().parents[3]  # src/rvd/cli/replay.py -> the repository


# --------------------------------------------------------------------------- controller re-run

def _raw_odometry(data):
    """(stamp, (frame, child, 13 numbers)) of an Odometry: the controller node's own decoder."""
    stamp, frame, child, fields = decode_odometry(data)
    return stamp, (frame, child, fields)


def bag_guard_config(metadata) -> GuardConfig:
    """The controller's guard of the run (``guard.*`` of its section in the bag's parameter file), else the defaults."""
    from rvd.base.yamlio import YamlError, loads

    values = {}
    for name, record in sorted(metadata.items()):
        if not name.startswith("params_file_") or "yaml" not in record:
            continue
        try:
            doc = loads(record["yaml"], name)
            section = doc.get("adaptive_controller", {}).get("ros__parameters", {}) or {}
            guard = section.get("guard", {}) or {}
        except (YamlError, AttributeError):
            continue
        values.update({k: v for k, v in guard.items() if k in GuardConfig.__dataclass_fields__})
    try:
        return GuardConfig(**values)
    except TypeError:
        return GuardConfig()


#: The default bound of ``--tolerance`` [N, N m]: the re-run is the same arithmetic on the same numbers
#: (float64 on the wire), so a step of the law differs by rounding at most (docs/verification.md).
DEFAULT_TOLERANCE = 1e-9
#: What the commander of a stamp is, where no node is named.
UNKNOWN, NOT_TAKEN = "unknown", "not taken"


def _results_of(bag, path: Path | None):
    """The plant's results of the run (``path``, else ``plant_results.npz`` beside the bag), or None."""
    if path is None:
        root = Path(getattr(bag, "path", bag))
        path = (root if root.is_dir() else root.parent) / "plant_results.npz"
        if not path.is_file():
            return None
    with np.load(path, allow_pickle=False) as d:
        return {k: (d[k].item() if d[k].shape == () else d[k]) for k in d.files}


def _unknown(n: int, disputed_from: int) -> str:
    why = f"{n} stamp(s) with a wrench have an unknown or disputed commander"
    if disputed_from >= 0:
        why += f" (disputed from step {disputed_from} on: two sources answered one stamp)"
    return why


class Commanders:
    """Who commanded each stamp (D80): the plant's per-step provenance (its results' ``commanded_by``,
    docs/authority.md), else the bag's step statuses (each names the node that answered the stamp)."""

    def __init__(self, statuses: dict[int, set], results: dict | None, period_ns: int):
        self.statuses, self.T_ns = statuses, int(period_ns)
        self.source = "results" if results is not None else ("bag step statuses" if statuses else "none")
        self.by_step, self.names, self.disputed_from = None, [], -1
        if results is not None:
            shares = json.loads(str(results.get("controllers_json", "[]")))
            self.names = [c["node"] for c in shares if str(c.get("node", "")).startswith("/")]
            self.by_step = np.asarray(results.get("commanded_by", np.zeros(0)), dtype=int)
            self.disputed_from = int(results.get("disputed_from_step", -1))

    def of(self, stamp_ns: int) -> str:
        """The node (``/name``), :data:`UNKNOWN`, or :data:`NOT_TAKEN` (no step the plant took: the
        final state's stamp, a watchdog step) where no step status names one node either."""
        k, rem = divmod(int(stamp_ns), self.T_ns)
        if rem:
            return UNKNOWN
        if 0 <= self.disputed_from <= k:
            return UNKNOWN
        named = self.statuses.get(int(stamp_ns), set())
        if self.by_step is not None and k < len(self.by_step):
            j = int(self.by_step[k])
            if j >= 0:
                return self.names[j] if j < len(self.names) else UNKNOWN
            if j == -1:
                return UNKNOWN
        if len(named) == 1:
            return next(iter(named))
        if len(named) > 1:
            return UNKNOWN          # two nodes said they answered it: a second source
        return NOT_TAKEN if self.by_step is not None else UNKNOWN


def _step_statuses(bag, losses: Losses) -> tuple[dict[int, set], set]:
    """({stamp: names of the step statuses of that stamp}, names whose step statuses are the law's:
    every diagnostic of the adaptive law, rvd.control.backstepping.DIAG_FIELDS)."""
    from rvd.control.backstepping import DIAG_FIELDS
    from rvd.sim.provenance import fqn
    from rvd.wire.codec import decode_diagnostic

    statuses: dict[int, set] = {}
    law: set = set()
    msgs = read_stamped(bag, (STATUS_TOPIC,), losses, decoders={STATUS_TOPIC: lambda d: (
        (lambda s: (s[0], (s[1], s[2])))(decode_diagnostic(d)))})
    for s in msgs[STATUS_TOPIC]:
        name, values = s.value
        if "h" not in values or not name:
            continue                # a counters status (no h), or nobody's
        statuses.setdefault(s.stamp_ns, set()).add(fqn(name))
        if all(k in values for k in DIAG_FIELDS):
            law.add(fqn(name))
    return statuses, law


def rerun_controller(bag, cfg, variant: str | None = None, guard: GuardConfig | None = None,
                     nodes=None, results: dict | None = None, tolerance: float = DEFAULT_TOLERANCE) -> dict:
    """Feed the bag's estimates and targets through a fresh controller; compare the wrenches of the
    steps the re-run law flew (D80).

    The estimates are taken in the order they were received and admitted by the live
    controller's own rules (:class:`rvd.sim.safety.EstimateAdmission`: the guard with the run's
    ``guard.*``; repeats, conflicts and older stamps refused), so a bag with poison in it replays
    as the run did. Freshness is judged against the recorder's simulated reception time only for
    a stamp nobody answered: a stamp with a recorded wrench or step status was fresh by the live
    controller's clock, whatever the recorder's says (under load a recorder takes an estimate
    later than the controller did, and its clock has moved on). Each admitted estimate is
    answered with the target of its own stamp (:class:`rvd.sim.pairing.Pairing`, the controller
    node's rule).

    Who flew each stamp (:class:`Commanders`): the plant's results (``results``, or
    ``plant_results.npz`` beside the bag), else the bag's step statuses. ``nodes``: the nodes the
    re-run law stands for (default: every node whose step statuses are the adaptive controller's).
    Only their stamps are compared (with the recorded wrench of that stamp closest to the re-run's);
    the stamps another node flew are counted by node and not computed, and the law is reset where
    the commander changes (an activation resets the adaptive state, docs/authority.md). Verdict:
    ``fail`` if a compared step differs by more than ``tolerance`` (``cannot tell`` instead when the
    bag lost estimates or targets: the law's state after the gap is not the live one's); else
    ``cannot tell`` if no step was compared or a stamp's commander is unknown or disputed; else ``pass``.
    """
    from rvd.control.backstepping import make_controller
    from rvd.sim.provenance import fqn

    losses = Losses()
    # the controller's decoder for estimates (the guard judges frames and numbers), the codec for the rest
    msgs = read_stamped(bag, (ESTIMATE_TOPIC, TARGET_TOPIC, WRENCH_TOPIC), losses,
                        decoders={ESTIMATE_TOPIC: _raw_odometry})
    statuses, law = _step_statuses(bag, losses)
    ours = {fqn(n) for n in nodes} if nodes else law
    who = Commanders(statuses, results, seconds_to_ns(cfg.timing.control_period_s))
    wrenches: dict[int, list] = {}
    for w in msgs[WRENCH_TOPIC]:
        wrenches.setdefault(w.stamp_ns, []).append(w.value)
    answered_live = set(wrenches) | set(statuses)   # admitted by the live controller, by its own clock
    mu = cfg.orbit.mu_m3ps2
    ctrl = make_controller(cfg, variant)
    ctrl.reset()
    admission = EstimateAdmission(guard)
    pairing = Pairing()
    max_diff = np.zeros(6)
    worst_t = None
    steps = unanswered = repeats = beyond = resets = 0
    others: dict[str, int] = {}
    last = None                     # the commander of the last stamp computed or skipped
    # estimates and targets in the order the recorder received them (as the controller did)
    arrivals = sorted([(s.order, ESTIMATE_TOPIC, s) for s in msgs[ESTIMATE_TOPIC]]
                      + [(s.order, TARGET_TOPIC, s) for s in msgs[TARGET_TOPIC]], key=lambda a: a[0])
    for _, topic, s in arrivals:
        if topic == TARGET_TOPIC:
            v = s.value
            _, pair = pairing.target(s.stamp_ns, tuple(v), target_from_fields(v[0:3], v[7:10], v[10:13], mu))
        else:
            frame, child, fields = s.value
            received = None if s.stamp_ns in answered_live else s.log_time_ns
            verdict = admission.admit(s.stamp_ns, frame, child, fields, received)
            if verdict == "repeat":
                repeats += 1
            if verdict != "new":
                continue
            x = relative_state_from_fields(fields[0:3], fields[3:7], fields[7:10], fields[10:13])
            verdict, pair = pairing.estimate(s.stamp_ns, tuple(fields), (fields, x))
        if pair is None:
            continue
        stamp, (fields, x), target = pair
        pairing.answered(stamp)
        admission.answered(stamp, fields)
        by = who.of(stamp)
        if by.startswith("/") and by not in ours:
            others[by] = others.get(by, 0) + 1      # another controller flew it: not this law's step
            last = by
            continue
        if by in ours and last is not None and last != by:
            ctrl.reset()                             # a hand-over to this node: its activation reset it
            resets += 1
        if by.startswith("/"):
            last = by
        recorded = wrenches.get(stamp)
        if not recorded:
            unanswered += 1         # no controller answered it (realtime: missed): the live law never computed it
            continue
        u = ctrl.compute(ns_to_seconds(stamp), x, target)
        if by == UNKNOWN:
            others[UNKNOWN] = others.get(UNKNOWN, 0) + 1
            continue
        if by == NOT_TAKEN:
            beyond += 1
            continue
        diffs = [np.abs(np.asarray(u, float) - w) for w in recorded]
        diff = min(diffs, key=lambda d: float(np.nan_to_num(d, nan=np.inf).max()))
        diff[np.isnan(diff)] = np.inf
        if diff.max() > max_diff.max():
            worst_t = ns_to_seconds(stamp)
        max_diff = np.maximum(max_diff, diff)
        steps += 1
    refused = dict(sorted(admission.refusals.counts.items()))
    biggest = float(max_diff.max()) if steps else math.nan
    lost = {t: n for t, n in ((t, sum(losses.by_topic().get(t, {}).values())) for t in (ESTIMATE_TOPIC, TARGET_TOPIC))
            if n}
    if steps and not biggest <= tolerance and lost:
        verdict, why = "cannot tell", (f"a compared step differs by {biggest:.3e} > {tolerance:.3e}, but the bag lost "
                                       + ", ".join(f"{n} {t}" for t, n in lost.items())
                                       + ": the law's state after the gap is not the live one's")
    elif steps and not biggest <= tolerance:
        verdict, why = "fail", f"a compared step differs by {biggest:.3e} > {tolerance:.3e}"
    elif steps == 0:
        verdict, why = "cannot tell", (f"no step was flown by {', '.join(sorted(ours))}" if ours else
                                       "no node of the bag published the re-run law's step statuses "
                                       "(name it with --node)")
        if others.get(UNKNOWN):
            why += f"; {_unknown(others[UNKNOWN], who.disputed_from)}"
    elif others.get(UNKNOWN):
        verdict, why = "cannot tell", _unknown(others[UNKNOWN], who.disputed_from)
    else:
        verdict, why = "pass", f"every compared step within {tolerance:.3e}"
    return {
        "bag": str(getattr(bag, "path", bag)),
        "controller": ctrl.variant,
        "nodes": sorted(ours),
        "provenance": who.source,
        "steps": steps,
        "flown_by_others": dict(sorted(others.items())),
        "not_taken": beyond,
        "resets_at_handover": resets,
        "estimates": len(msgs[ESTIMATE_TOPIC]),
        "estimates_repeated": repeats,
        "estimates_refused": refused,
        "estimates_without_wrench": unanswered,
        "estimates_without_target": pairing.unanswered_no_target + pairing.waiting,
        "max_abs_diff": {a: float(d) for a, d in zip(WRENCH_AXES, max_diff)},
        "max": biggest,
        "worst_t_s": worst_t,
        "tolerance": tolerance,
        "verdict": verdict,
        "why": why,
        "pass": verdict == "pass",
        "skipped": losses.by_topic(),
        "skipped_total": losses.total,
        "skipped_lines": losses.lines(),
    }


def _print_result(res: dict) -> None:
    print(f"bag:        {res['bag']}")
    print(f"controller: {res['controller']} (fresh, offline), standing for "
          f"{', '.join(res['nodes']) or 'no node'}; who flew each step: {res['provenance']}")
    print(f"steps compared: {res['steps']} of {res['estimates']} estimates "
          f"({res['estimates_without_wrench']} without a recorded wrench, "
          f"{res['estimates_without_target']} without the target of their stamp, "
          f"{res['not_taken']} answered but taken by no step)")
    if res["flown_by_others"]:
        print("not compared, flown by: " + ", ".join(f"{n} {c} stamps" for n, c in res["flown_by_others"].items()))
    print("axis  max |u_replay - u_recorded|")
    for axis, unit in zip(WRENCH_AXES, ("N",) * 3 + ("N m",) * 3):
        print(f"{axis:<5} {res['max_abs_diff'][axis]:.3e} {unit}")
    line = f"max   {res['max']:.3e}"
    if res["worst_t_s"] is not None:
        line += f" (at t = {res['worst_t_s']:.9g} s)"
    print(line + f"  tolerance {res['tolerance']:.3e}")
    print(f"verdict: {res['verdict'].upper()} ({res['why']})")


def _cmd_rerun(args, extra: list[str]) -> int:
    if extra:
        print(f"rvd-replay: unrecognized arguments with --rerun-controller: {' '.join(extra)}",
              file=sys.stderr)
        return exitcodes.USAGE
    tolerance = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
    if not tolerance >= 0 or not math.isfinite(tolerance):
        print(f"rvd-replay: --tolerance must be a finite number >= 0, not {args.tolerance}", file=sys.stderr)
        return exitcodes.USAGE
    try:
        reader = open_checked(args.bag, args.allow_damaged, "rvd-replay")
        if reader is None:
            return exitcodes.FAILURE
        if args.config is not None:
            cfg = load_scenario_checked(args.config)
        else:
            cfg = bag_scenario(reader)
            if cfg is None:
                print(f"rvd-replay: {args.bag} has no 'scenario' metadata record; "
                      "give the scenario with --config FILE", file=sys.stderr)
                return exitcodes.USAGE
        results = None if args.no_results else _results_of(args.bag, args.results)
    except ConfigError as exc:
        print(f"rvd-replay: invalid configuration: {exc}", file=sys.stderr)
        return exitcodes.USAGE
    except (FileNotFoundError, ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        print(f"rvd-replay: {exc}", file=sys.stderr)
        return exitcodes.FAILURE
    try:
        res = rerun_controller(reader, cfg, args.controller, bag_guard_config(reader.metadata()),
                               nodes=args.node, results=results, tolerance=tolerance)
    except (FileNotFoundError, ValueError, KeyError, TypeError, IndexError) as exc:
        print(f"rvd-replay: the run's records cannot be read: {exc}", file=sys.stderr)
        return exitcodes.FAILURE
    print_skipped("rvd-replay", args.bag, res["skipped_lines"])
    _print_result(res)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return {"pass": exitcodes.OK, "fail": exitcodes.FAILURE}.get(res["verdict"], exitcodes.CANNOT_TELL)


# --------------------------------------------------------------------------- republishing

def player_candidates() -> list[tuple[Path, Path | None]]:
    """(executable, workspace install prefix or None) candidates for ``bag_player``, in order.

    The prefix is given for the repository workspace only, which may be built but not sourced.
    """
    out: list[tuple[Path, Path | None]] = []
    explicit = os.environ.get("RVD_BAG_PLAYER")
    if explicit:
        out.append((Path(explicit), None))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            out.append((Path(prefix) / "lib" / PACKAGE / PLAYER, None))
    ws = Path(os.environ.get("RVD_ROS2_WS") or REPO_ROOT / "ros2_ws")
    for prefix in (ws / "install" / PACKAGE, ws / "install"):  # isolated, then merged install
        out.append((prefix / "lib" / PACKAGE / PLAYER, prefix))
    return out


def find_bag_player() -> tuple[Path, Path | None] | None:
    """The first existing ``bag_player`` and, if found in an unsourced workspace, its prefix."""
    for path, prefix in player_candidates():
        if path.is_file():
            return path, prefix
    return None


def _workspace_env(prefix: Path) -> dict[str, str]:
    """The environment of a workspace that was built but not sourced (its Python path, prefix)."""
    env = dict(os.environ)
    site = sorted(glob.glob(str(prefix / "lib" / "python3*" / "site-packages")))
    if site:
        env["PYTHONPATH"] = os.pathsep.join(site + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    ament = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if str(prefix) not in ament:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix)] + ament)
    return env


def player_arguments(args, extra: list[str]) -> list[str]:
    """The command line handed to ``bag_player``: BAG then the playback options given."""
    out = [str(args.bag)]
    if args.rate is not None:
        out += ["--rate", repr(args.rate)]
    if args.start_offset is not None:
        out += ["--start-offset", repr(args.start_offset)]
    if args.topics:
        out += ["--topics", *args.topics]
    if args.loop:
        out.append("--loop")
    return out + list(extra)


def _cmd_play(args, extra: list[str]) -> int:
    if (args.controller or args.config or args.json or args.tolerance is not None or args.node or args.results
            or args.no_results):
        print("rvd-replay: --controller, --config, --json, --tolerance, --node, --results and --no-results need "
              "--rerun-controller",
              file=sys.stderr)
        return exitcodes.USAGE
    try:
        if open_checked(args.bag, args.allow_damaged, "rvd-replay") is None:
            return exitcodes.FAILURE
    except FileNotFoundError as exc:
        print(f"rvd-replay: {exc}", file=sys.stderr)
        return exitcodes.FAILURE
    found = find_bag_player()
    if found is None:
        tried = "\n  ".join(str(p) for p, _ in player_candidates())
        print("rvd-replay: republishing a bag onto DDS needs the ROS 2 workspace's "
              f"'{PLAYER}' executable (package {PACKAGE}), which was not found. Tried:\n  {tried}\n"
              f"Build and source the workspace first:\n"
              f"  cd {REPO_ROOT / 'ros2_ws'} && colcon build && source install/setup.bash\n"
              "(or compare the controller offline, without ROS: rvd-replay BAG --rerun-controller)",
              file=sys.stderr)
        return exitcodes.FAILURE
    path, prefix = found
    argv = player_arguments(args, extra)
    env = _workspace_env(prefix) if prefix is not None else dict(os.environ)
    cmd = [str(path), *argv] if os.access(path, os.X_OK) else [sys.executable, str(path), *argv]
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execve(cmd[0], cmd, env)
    except OSError as exc:
        print(f"rvd-replay: cannot run {path}: {exc}", file=sys.stderr)
        return exitcodes.FAILURE
    return 0  # pragma: no cover (execve does not return)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvd-replay", description=plain(__doc__.splitlines()[0]),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=plain("\n".join(__doc__.splitlines()[2:])))
    p.add_argument("bag", type=Path, metavar="BAG", help="bag directory or .mcap file")
    off = p.add_argument_group("offline controller re-run")
    off.add_argument("--rerun-controller", action="store_true",
                     help="re-run a fresh controller on the recorded estimates and compare wrenches")
    off.add_argument("--controller", choices=VARIANTS, help="controller variant (default: the scenario's)")
    off.add_argument("--config", type=Path, help="scenario YAML instead of the bag's scenario record")
    off.add_argument("--json", type=Path, help="write the comparison as JSON here")
    off.add_argument("--tolerance", type=float,
                     help=f"bound of a compared step [N, N m] (default {DEFAULT_TOLERANCE:g}); beyond it: FAIL")
    off.add_argument("--node", nargs="+", metavar="NAME",
                     help="the node(s) the re-run law stands for (default: the nodes whose step statuses are the "
                          "adaptive controller's); only their steps are compared")
    off.add_argument("--results", type=Path,
                     help="the plant's results of the run (default: plant_results.npz beside the bag)")
    off.add_argument("--no-results", action="store_true",
                     help="ignore the plant's results: who flew each step from the bag's step statuses only")
    p.add_argument("--allow-damaged", action="store_true",
                   help="go on with what is readable of a damaged bag (default: stop, exit 1)")
    play = p.add_argument_group("republishing onto DDS (bag_player of the ROS workspace)")
    play.add_argument("--rate", type=float, help="playback rate factor")
    play.add_argument("--start-offset", type=float, help="start this many seconds into the bag")
    play.add_argument("--topics", nargs="+", help="republish only these topics")
    play.add_argument("--loop", action="store_true", help="play in a loop")
    return p


def main(argv=None) -> int:
    args, extra = _parser().parse_known_args(argv)
    if args.rerun_controller:
        return _cmd_rerun(args, extra)
    return _cmd_play(args, extra)


if __name__ == "__main__":
    sys.exit(main())
