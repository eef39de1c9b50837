"""Statistics of a campaign, from its table (and retained series) alone.

* success probability with a 95 % Clopper-Pearson interval (``scipy.stats.binomtest``);
* percentiles 50/90/99 and the maximum of every metric column, over the runs where it is defined
  (a diverged run has no final error: it counts as a failure, never as a small value);
* percentile envelopes of each retained series over time;
* sensitivity: Spearman's rank correlation (``scipy.stats.spearmanr``) of each dispersed parameter
  with success and with the final position error, ranked by the strength of the first;
* the worst runs, with the command that re-runs each;
* paired differences of two campaigns on the same draws (``rvd-mc compare``).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import stats

from rvd.campaign.spec import metric_columns

PERCENTILES = (50, 90, 99)
ENVELOPE = (50, 90, 99, 100)
CI_METHOD = "clopper-pearson"
STATUS_ORDER = ("error", "diverged", "failed", "ok")


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """The Parquet table as {column: numpy array} (nulls as NaN in numeric columns, None in text)."""
    import pyarrow.parquet as pq
    t = pq.read_table(path)
    out = {}
    for name in t.column_names:
        col = t.column(name)
        if str(col.type) in ("string", "large_string"):
            out[name] = np.array(col.to_pylist(), dtype=object)
        else:
            out[name] = np.array([np.nan if v is None else v for v in col.to_pylist()], dtype=float)
    return out


def success_interval(k: int, n: int) -> tuple[float, float]:
    """95 % Clopper-Pearson interval of a success probability with k successes in n runs."""
    if n == 0:
        return (0.0, 1.0)
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    return (float(ci.low), float(ci.high))


def percentiles(values: np.ndarray) -> dict:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"p{p}": None for p in PERCENTILES} | {"max": None, "n": 0}
    out = {f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES}
    return out | {"max": float(v.max()), "n": int(v.size)}


def sensitivity(table: dict, params: list[str]) -> list[dict]:
    """Spearman rho of each parameter with success (1/0) and with final_position_error_m, strongest first."""
    ok = (table["status"] == "ok").astype(float)
    err = table["final_position_error_m"]
    out = []
    for p in params:
        x = table[p]
        if x.dtype == object:
            continue                                   # a choice of text: see the report's figures
        rho_s = _spearman(x, ok)
        fin = np.isfinite(err) & np.isfinite(x)
        rho_e = _spearman(x[fin], err[fin])
        out.append({"parameter": p, "rho_success": rho_s[0], "p_success": rho_s[1],
                    "rho_final_position_error": rho_e[0], "p_final_position_error": rho_e[1]})
    def key(d):
        return (
            -(abs(d["rho_success"]) if d["rho_success"] is not None else -1.0),
            -(abs(d["rho_final_position_error"]) if d["rho_final_position_error"] is not None else -1.0),
        )
    return sorted(out, key=key)


def _spearman(a, b):
    if len(a) < 3 or np.all(a == a[0]) or np.all(b == b[0]):
        return (None, None)
    r = stats.spearmanr(a, b)
    return (float(r.statistic), float(r.pvalue))


def worst_runs(table: dict, n: int = 10) -> list[dict]:
    """The n worst runs: errors, then diverged, then failed, then ok; within each the largest final error."""
    order = sorted(
        range(len(table["run"])),
        key=lambda i: (
            STATUS_ORDER.index(table["status"][i]),
            -(
                table["final_position_error_m"][i]
                if np.isfinite(table["final_position_error_m"][i])
                else np.inf
            ),
        ),
    )
    return [
        {
            "run": int(table["run"][i]),
            "status": table["status"][i],
            "reason": table["reason"][i] or "",
            "final_position_error_m": _f(table["final_position_error_m"][i]),
            "final_attitude_error_mrp": _f(table["final_attitude_error_mrp"][i]),
        }
        for i in order[:n]
    ]


def rerun_command(directory: str | Path, run: int) -> str:
    return f"rvd-mc extract {directory} --run {run} -o run{run}.yaml && rvd-sim --config run{run}.yaml"


def summary(
    table: dict, params: list[str], wall_s: float | None = None, directory: str | Path = "DIR"
) -> dict:
    """The keys of ``summary.json`` (see docs/campaigns.md)."""
    n = len(table["run"])
    k = int(np.count_nonzero(table["status"] == "ok"))
    lo, hi = success_interval(k, n)
    worst = worst_runs(table)
    for w in worst:
        w["command"] = rerun_command(directory, w["run"])
    return {
        "runs": n,
        "succeeded": k,
        "success_rate": k / n if n else None,
        "success_ci95": [lo, hi],
        "ci_method": CI_METHOD,
        "status_counts": {s: int(np.count_nonzero(table["status"] == s)) for s in STATUS_ORDER[::-1]},
        "percentiles": {c: percentiles(table[c]) for c in metric_columns() if c in table},
        "wall_s": wall_s,
        "sensitivity": sensitivity(table, params),
        "worst_runs": worst,
    }


def envelopes(series: np.ndarray) -> dict[str, np.ndarray]:
    """Per-time percentiles over runs of one retained series (runs, samples), NaN-aware."""
    out = {}
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for p in ENVELOPE:
                out[f"p{p}"] = np.nanpercentile(series, p, axis=0)
    return out


def paired(a: dict, b: dict, params: list[str]) -> dict:
    """Paired differences B - A of two campaigns on the same draws (ValueError if the draws differ)."""
    if len(a["run"]) != len(b["run"]) or not np.array_equal(a["run"], b["run"]):
        raise ValueError("the two campaigns have different runs")
    for p in params:
        if p not in a or p not in b:
            raise ValueError(f"parameter {p} is dispersed in one campaign only")
        same = (
            (a[p] == b[p]) if a[p].dtype == object else ((a[p] == b[p]) | (np.isnan(a[p]) & np.isnan(b[p])))
        )
        if not np.all(same):
            raise ValueError(f"not the same draws: {p} differs (same seed and dispersions needed)")
    ok_a, ok_b = a["status"] == "ok", b["status"] == "ok"
    only_a, only_b = int(np.sum(ok_a & ~ok_b)), int(np.sum(~ok_a & ok_b))
    mc = stats.binomtest(min(only_a, only_b), only_a + only_b).pvalue if only_a + only_b else 1.0
    metrics = {}
    for c in metric_columns():
        if c not in a or c not in b:
            continue
        d = b[c] - a[c]
        d = d[np.isfinite(d)]
        if d.size == 0:
            continue
        nz = d[d != 0]
        p = float(stats.wilcoxon(nz).pvalue) if nz.size >= 10 else None
        metrics[c] = {
            "n": int(d.size),
            "mean": float(d.mean()),
            "median": float(np.median(d)),
            "p10": float(np.percentile(d, 10)),
            "p90": float(np.percentile(d, 90)),
            "b_lower": float(np.mean(d < 0)),
            "p_wilcoxon": p,
        }
    return {
        "runs": int(len(a["run"])),
        "success_a": int(ok_a.sum()),
        "success_b": int(ok_b.sum()),
        "ok_a_only": only_a,
        "ok_b_only": only_b,
        "p_mcnemar": float(mc),
        "metrics": metrics,
    }


def _f(v):
    return float(v) if v is not None and math.isfinite(v) else None
