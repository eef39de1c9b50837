"""``rvd-mc report``: summary.json and one self-contained HTML page (figures embedded), as rvd-report."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import MaxNLocator, ScalarFormatter  # noqa: E402

from rvd import __version__  # noqa: E402
from rvd.campaign import stats  # noqa: E402
from rvd.campaign.store import CampaignStore  # noqa: E402
from rvd.report import html as page_html  # noqa: E402  (the style of every rvd report)
from rvd.report.html import esc  # noqa: E402
from rvd.base.yamlio import dumps  # noqa: E402

KEY_METRICS = (
    "final_position_error_m",
    "final_attitude_error_mrp",
    "settle_time_position_0p1m_s",
    "settle_time_attitude_1e-3_s",
    "force_impulse_Ns",
    "torque_impulse_Nms",
)
COLOURS = {"ok": "tab:green", "failed": "tab:orange", "diverged": "tab:red", "error": "black"}
UNITS = {
    "r_norm": "|r| [m]",
    "sigma_norm": "|sigma| [-]",
    "v_norm": "|v| [m/s]",
    "omega_norm": "|omega| [rad/s]",
    "f_norm": "|f| [N]",
    "tau_norm": "|tau| [N m]",
    "h": "h [-]",
}


def summarize(store: CampaignStore) -> tuple[dict, dict]:
    """(summary, table) of a campaign directory; writes summary.json."""
    camp, _, _ = store.load()
    table = stats.read_table(store.path / "runs.parquet")
    params = [c for c in camp.param_columns() if c in table]
    summ = stats.summary(table, params, store.wall_s(), store.path)
    summ["engine"] = store.engine()          # what produced the rows (D64)
    nodes = sorted({n for n in table["controller_node"] if n}) if "controller_node" in table else []
    summ["controller_nodes"] = nodes
    (store.path / "summary.json").write_text(json.dumps(summ, indent=2) + "\n")
    return summ, table


def _png(fig) -> bytes:
    return page_html.figure_png(fig)


def fig_envelopes(store: CampaignStore) -> str | None:
    info = store.series_info()
    arr = np.asarray(store.series())
    if arr.size == 0:
        return None
    names, t = info["series"], np.asarray(info["t_s"])
    fig, axs = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names)), sharex=True, squeeze=False)
    for ax, j in zip(axs[:, 0], range(len(names))):
        env = stats.envelopes(arr[:, j, :])
        for p, style in (("p50", "-"), ("p90", "--"), ("p99", ":"), ("p100", "-")):
            ax.plot(t, env[p], style, lw=1.0 if p != "p100" else 0.5, label=p.replace("p100", "max"))
        if names[j] != "h":
            ax.set_yscale("log")
        ax.set_ylabel(UNITS.get(names[j], names[j]))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle("percentile envelopes over the runs")
    fig.tight_layout()
    return _png(fig)


def cdf_figure(table: dict):
    """The figure of the key metrics' empirical CDFs (its x tick labels never overlap: :func:`_spaced_ticks`)."""
    fig, axs = plt.subplots(2, 3, figsize=(10, 5.5))
    for ax, c in zip(axs.ravel(), KEY_METRICS):
        v = np.sort(table[c][np.isfinite(table[c])])
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / len(table[c]), where="post")
            if v.min() > 0 and v.max() / v.min() > 100:
                ax.set_xscale("log")
        ax.set_title(c, fontsize=8)
        ax.set_ylim(0, 1)
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_ylabel("fraction of runs")
    fig.suptitle("empirical CDFs (of all runs; an undefined value, e.g. a diverged run, never reaches 1)")
    fig.tight_layout()
    _spaced_ticks(fig, axs.ravel())
    return fig


def _spaced_ticks(fig, axes) -> None:
    """A linear x axis of a narrow range (e.g. 0.0031232 ... 0.0031246) gets a common offset and scale in
    the axis corner and fewer ticks until no two labels overlap on the rendered page (one draw per round,
    for every axis still overlapping)."""
    pending = [ax for ax in axes if ax.get_xscale() == "linear"]
    for ax in pending:
        fmt = ScalarFormatter(useOffset=True, useMathText=True)
        fmt.set_powerlimits((-2, 3))
        ax.xaxis.set_major_formatter(fmt)
    for nbins in (6, 4, 3, 2, 1):
        for ax in pending:
            ax.xaxis.set_major_locator(MaxNLocator(nbins=nbins))
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        pending = [ax for ax in pending if _overlapping(ax, renderer)]
        if not pending:
            return


def _overlapping(ax, renderer) -> bool:
    boxes = [t.get_window_extent(renderer) for t in ax.get_xticklabels() if t.get_text()]
    return any(a.overlaps(b) for a, b in zip(boxes, boxes[1:]))


def fig_cdfs(table: dict) -> str:
    return _png(cdf_figure(table))


def fig_outcome(table: dict, params: list[str]) -> str | None:
    num = [p for p in params if table[p].dtype != object]
    if not num:
        return None
    cols = 3
    rows = -(-len(num) // cols)
    fig, axs = plt.subplots(rows, cols, figsize=(10, 2.6 * rows), squeeze=False)
    err = table["final_position_error_m"]
    y = np.where(np.isfinite(err), err, np.nanmax(err) * 10 if np.isfinite(err).any() else 1.0)
    for ax, p in zip(axs.ravel(), num):
        for s, col in COLOURS.items():
            m = table["status"] == s
            if m.any():
                ax.scatter(table[p][m], y[m], s=4, c=col, label=s)
        ax.set_yscale("log")
        ax.set_title(p, fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in axs.ravel()[len(num) :]:
        ax.axis("off")
    axs[0, 0].legend(fontsize=7)
    axs[0, 0].set_ylabel("final |r| [m]")
    fig.suptitle("final position error against each dispersed parameter (coloured by status)")
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    return _png(fig)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _engine_text(summ: dict) -> str:
    e = summ.get("engine", {})
    if e.get("engine") != "dds":
        return "in process"
    return (f"dds (the nodes over DDS), controller {e.get('controller')}"
            + (f": {', '.join(summ['controller_nodes'])}" if summ.get("controller_nodes") else ""))


def render(store: CampaignStore, summ: dict, table: dict) -> str:
    camp, runs, doc = store.load()
    params = [c for c in camp.param_columns() if c in table]
    lo, hi = summ["success_ci95"]
    prov = doc.get("provenance", {})
    parts = [
        f"<h1>Dispersion campaign: {esc(camp.name)}</h1>",
        page_html.generated_line(
            "rvd-mc", __version__,
            f"from <code>{esc(str(store.path))}</code>: {summ['runs']} of {runs} runs, seed {camp.seed}, "
            f"git {esc(str(prov.get('git_commit', '?'))[:12])}; engine {esc(_engine_text(summ))}."),
        "<h2>Outcome</h2>",
        page_html.table(
            ["runs", "succeeded", "success rate", "95 % interval (Clopper-Pearson)", "wall time [s]"],
            [
                [
                    str(summ["runs"]),
                    str(summ["succeeded"]),
                    _fmt(summ["success_rate"]),
                    f"[{lo:.4f}, {hi:.4f}]",
                    _fmt(summ["wall_s"]),
                ]
            ],
        ),
        page_html.table(list(summ["status_counts"]), [[str(v) for v in summ["status_counts"].values()]]),
        "<p>Criteria: " + esc("; ".join(c.describe() for c in camp.criteria)) + "; no divergence.</p>",
        "<h2>Metrics (over the runs where defined)</h2>",
        page_html.table(
            ["metric", "p50", "p90", "p99", "max", "runs"],
            [
                [c] + [_fmt(v[k]) for k in ("p50", "p90", "p99", "max", "n")]
                for c, v in summ["percentiles"].items()
            ],
        ),
    ]
    env = fig_envelopes(store)
    if env:
        parts.append(page_html.figure(env, "envelopes"))
    parts.append(page_html.figure(fig_cdfs(table), "cdfs"))
    parts.append("<h2>What drives the outcome (Spearman rank correlation)</h2>")
    parts.append(
        page_html.table(
            ["parameter", "rho with success", "p", "rho with final |r|", "p"],
            [
                [
                    s["parameter"],
                    _fmt(s["rho_success"]),
                    _fmt(s["p_success"]),
                    _fmt(s["rho_final_position_error"]),
                    _fmt(s["p_final_position_error"]),
                ]
                for s in summ["sensitivity"]
            ],
        )
    )
    out = fig_outcome(table, params)
    if out:
        parts.append(page_html.figure(out, "outcome"))
    parts.append("<h2>Worst runs</h2>")
    parts.append(
        page_html.table(
            ["run", "status", "reason", "final |r| [m]", "final |sigma|", "re-run"],
            [
                [
                    str(w["run"]),
                    w["status"],
                    w["reason"],
                    _fmt(w["final_position_error_m"]),
                    _fmt(w["final_attitude_error_mrp"]),
                    w["command"],
                ]
                for w in summ["worst_runs"]
            ],
        )
    )
    parts.append("<h2>Campaign file (as run)</h2>")
    parts.append(f"<pre>{esc(dumps(doc))}</pre>")
    return page_html.page(f"rvd campaign: {camp.name}", parts)


def write_report(store: CampaignStore, out_dir: Path | None = None) -> tuple[dict, Path]:
    summ, table = summarize(store)
    out = Path(out_dir) if out_dir else store.path
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(render(store, summ, table), encoding="utf-8")
    return summ, path
