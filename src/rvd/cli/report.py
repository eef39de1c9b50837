"""``rvd-report``: the metrics table, JSON, figures and a one-file HTML report of recorded bags.

    rvd-report BAG [BAG ...] --out DIR [--labels L [L ...]] [--state truth|estimate]
               [--allow-damaged]

Prints the same table as rvd-sim (one column per bag) and writes into DIR:
metrics.json (one bag: rvd-sim's keys; several: {label: metrics}), the rvd-sim figure set
(Figs. 2-4 per bag, named fig2_translation_<i>.png ... for the i-th bag, from 0, when there
are several; Figs. 7-10 overlaying the bags, only for two or more) and report.html (the bags,
the metrics, the scenario summary and the figures embedded as PNG, each with a caption saying
what it shows).

Each bag is checked first (rvd-bag check): a damaged bag stops the report with one line
and exit code 1, unless --allow-damaged is given (then a warning, and what was skipped is
counted). Messages that cannot be used are skipped, with the reason the node's own decoder gives
(rvd.wire.codec; a status value that is not a number is ``bad_value``), and counted on stderr
and in the report's bag table.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rvd import __version__
from rvd.base import exitcodes
from rvd.base.progress import Progress
from rvd.cli.bag import open_checked, print_skipped
from rvd.cli.helptext import plain
from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.recording.runs import bag_name, load_run
from rvd.report import html as page_html
from rvd.report.html import esc
from rvd.sim.metrics import METRIC_KEYS, compute_metrics, format_table, format_value, network_coverage
from rvd.wire.names import STATE_TOPICS


def default_labels(bags: list[str]) -> list[str]:
    """Bag names, made unique with ``#i`` where two bags share one."""
    names = [bag_name(b) for b in bags]
    if len(set(names)) == len(names):
        return names
    return [f"{n}#{i}" if names.count(n) > 1 else n for i, n in enumerate(names)]


def scenario_summary(cfg: ScenarioConfig) -> list[tuple[str, str]]:
    """The scenario's headline numbers as (name, value) rows."""
    c, o, s, e, i, tm = (cfg.controller, cfg.orbit, cfg.spacecraft, cfg.estimate, cfg.initial_state,
                         cfg.timing)
    K1, K2 = c.gain_diagonals()
    n, sw, d = cfg.network, cfg.switching, cfg.disturbance

    def vec(v):
        return "[" + ", ".join(f"{float(x):g}" for x in v) + "]"

    return [
        ("controller variant", c.variant),
        ("gains", f"preset ({c.gains})" if not (c.K1 or c.K2) else "explicit"),
        ("K1 diagonal", vec(K1)),
        ("K2 diagonal", vec(K2)),
        ("control period / plant step [s]", f"{tm.control_period_s:g} / {tm.plant_step_s:g}"),
        ("scenario duration [s]", f"{tm.duration_s:g}"),
        ("orbit eccentricity", f"{o.eccentricity:g}"),
        ("perigee altitude [m]", f"{o.perigee_altitude_m:g}"),
        ("true anomaly at t=0 [rad]", f"{o.true_anomaly0_rad:g}"),
        ("pursuer mass [kg] (true / model)", f"{s.mass_kg:g} / {e.mass_kg:g}"),
        ("inertia [kg m^2] (true / model)", f"{vec(s.inertia_kgm2)} / {vec(e.inertia_kgm2)}"),
        ("disturbance force / torque amplitude",
         f"{vec(d.force_amplitude_N)} / {vec(d.torque_amplitude_Nm)}"),
        ("initial r [m] / v [m/s]", f"{vec(i.r_m)} / {vec(i.v_mps)}"),
        ("initial sigma / omega [rad/s]", f"{vec(i.sigma)} / {vec(i.omega_radps)}"),
        ("RBF network (nodes, iota, spread)", f"{n.nodes}, {n.iota:g}, {n.spread_factor:g}"),
        ("switching (mode, order)", f"{sw.mode}, {sw.order}"),
    ]


_BAG_COLUMNS = ["label", "bag", "path", "state from", "t [s]", "steps", "wrench", "skipped messages",
                "bag problems", "software", "command line"]
_LONG = {"path", "software", "command line"}


def render_html(labels: list[str], metrics: dict[str, dict], infos: list[dict],
                cfgs: list[ScenarioConfig], figures: list[Path]) -> str:
    """The self-contained report page (long cells wrap: the page is never wider than the window)."""
    from rvd.report.plots import caption
    parts = [
        "<h1>Rendezvous and docking: recorded run report</h1>",
        page_html.generated_line("rvd-report", __version__, f"from {len(labels)} bag(s)."),
        "<h2>Bags</h2>",
    ]
    bag_rows = []
    for label, info in zip(labels, infos):
        sw = info["metadata"].get("software", {})
        cmd = info["metadata"].get("command_line", {})
        bag_rows.append([
            label, info["name"], info["bag"], info["state_topic"],
            f"{info['t_start_s']:g} .. {info['t_end_s']:g}", str(info["steps"]),
            f"{info['wrench_matched']} matched, {info['wrench_held']} held",
            "; ".join(info["skipped_lines"]) or "none",
            f"{len(info['problems'])} ({info['problems'][0]})" if info["problems"] else "none",
            ", ".join(f"{k}={v}" for k, v in sw.items()) or "-",
            " ".join(str(v) for v in cmd.values()) or "-",
        ])
    cols = "".join('<col class="long">' if c in _LONG else "<col>" for c in _BAG_COLUMNS)
    parts.append(page_html.table(_BAG_COLUMNS, bag_rows, cls="bags", cols=cols))
    parts.append("<h2>Metrics</h2>")
    rows = []
    for k in METRIC_KEYS:
        name = k + (" (nn/blend/robust)" if k == "h_fraction" else "")
        rows.append([name] + [format_value(metrics[lb][k]) for lb in labels])
    parts.append(page_html.table(["metric"] + labels, rows))
    parts.append("<h2>Scenario</h2>")
    summaries = [scenario_summary(c) for c in cfgs]
    rows = [[name] + [s[j][1] for s in summaries] for j, (name, _) in enumerate(summaries[0])]
    parts.append(page_html.table(["parameter"] + labels, rows))
    for label, info in zip(labels, infos):
        parts.append(f"<details><summary>full scenario of {esc(label)} (YAML)</summary>"
                     f"<pre>{esc(info['scenario_yaml'])}</pre></details>")
    parts.append("<h2>Figures</h2>")
    if len(labels) > 1:
        parts.append("<p>Files named <code>_0</code>, <code>_1</code>, ... belong to the bags in the order given "
                     f"({esc(', '.join(f'{i}: {lb}' for i, lb in enumerate(labels)))}); Figs. 7-10 overlay them.</p>")
    for path in figures:
        text = caption(path, labels)
        parts.append(page_html.figure(Path(path), text, f"{esc(text)} <code>{esc(path.name)}</code>"))
    return page_html.page(f"rvd report: {', '.join(labels)}", parts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rvd-report", description=plain(__doc__.splitlines()[0]))
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directory or .mcap file")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--labels", nargs="+", help="one label per bag (default: the bag names)")
    p.add_argument("--state", choices=sorted(STATE_TOPICS), default="truth",
                   help="relative state from the truth (default) or the estimate topic")
    p.add_argument("--allow-damaged", action="store_true",
                   help="report a damaged bag from what is readable (default: stop, exit 1)")
    args = p.parse_args(argv)
    if args.labels is not None and len(args.labels) != len(args.bags):
        p.error(f"--labels: {len(args.labels)} labels for {len(args.bags)} bags")
    labels = args.labels or default_labels(args.bags)
    if len(set(labels)) != len(labels):
        p.error("--labels: labels must be unique")
    runs, cfgs, infos = [], [], []
    shown = Progress(len(args.bags) + 1, "rvd-report", "steps", fmt=lambda v: f"{v:.0f}")
    for bag, label in zip(args.bags, labels):
        try:
            reader = open_checked(bag, args.allow_damaged, "rvd-report")
            if reader is None:
                return exitcodes.FAILURE
            run, cfg, info = load_run(reader, state=args.state, label=label)
        except ConfigError as exc:
            print(f"rvd-report: {bag}: invalid scenario record: {exc}", file=sys.stderr)
            return exitcodes.USAGE
        except (FileNotFoundError, ValueError) as exc:
            print(f"rvd-report: {exc}", file=sys.stderr)
            return exitcodes.FAILURE
        print_skipped("rvd-report", bag, info["skipped_lines"])
        shown.update(1, read=label)
        runs.append(run)
        cfgs.append(cfg)
        infos.append(info)
    # the network's coverage, as the launcher computes it: of the recorded truth, with the bag's own scenario,
    # for a run flown by the adaptive law (its step statuses carry the law's diagnostics); none otherwise
    metrics = {lb: compute_metrics(r.t, r.x, r.u, r.h, coverage=network_coverage(cfg, r.t, r.x)
                                   if cfg is not None and r.diag is not None and r.diag.size else None)
               for lb, r, cfg in zip(labels, runs, cfgs)}
    table = format_table(metrics)
    print(table)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    payload = metrics[labels[0]] if len(labels) == 1 else metrics
    (out / "metrics.json").write_text(json.dumps(payload, indent=2) + "\n")

    from rvd.report.plots import figure_set
    from rvd.sim.closed_loop import approximation_error
    errs = {}
    for i, (run, cfg, info) in enumerate(zip(runs, cfgs, infos)):
        if run.diag is not None and info["variant"] != "nominal" and args.state == "truth":
            errs[i] = approximation_error(run, cfg)
    figures = figure_set(runs, out, errs)
    shown.update(1, figures=len(figures))
    shown.close()
    (out / "report.html").write_text(render_html(labels, metrics, infos, cfgs, figures), encoding="utf-8")
    print(f"wrote metrics.json, {len(figures)} figures and report.html to {out}", file=sys.stderr)
    return exitcodes.OK


if __name__ == "__main__":
    sys.exit(main())
