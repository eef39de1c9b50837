"""The campaign directory: the campaign as run, the table of runs, the retained series, resume.

Files of ``DIR``:

* ``campaign.yaml``: the campaign document as run (base scenario inlined), the number of runs, and
  provenance (versions, git commit, command line);
* ``runs.jsonl``: one JSON line per finished run, appended and flushed as each run finishes (the
  journal: a crash or Ctrl-C loses only the runs in flight); ``--resume`` runs what is not in it;
* ``runs.parquet`` (and ``runs.csv`` on request): the table, one row per run sorted by ``run``, written
  from the journal every 30 s, at the end of a session and by ``rvd-mc report`` (pandas, polars and
  pyarrow read it directly);
* ``series.npy``: the retained series, one array (runs, series, samples) float64, NaN where a run has
  no value (not run yet, or ended early), written in place through a memory map; ``series.json``
  names the series and their sample times;
* ``sessions.json``: wall time and runs of each ``rvd-mc run`` session (``summary.json``'s ``wall_s``).
"""
from __future__ import annotations

import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


from rvd import __version__
from rvd.base.yamlio import YamlError, dumps
from rvd.base.yamlio import load as load_yaml
from rvd.campaign.runner import RunResult, samples_per_run
from rvd.campaign.spec import Campaign, metric_columns, parse_campaign
from rvd.params.scenario import ConfigError

COUNTERS = ("steps", "held_steps", "watchdog_steps", "dropped_samples")
ORIGIN = ("engine", "controller_node")      # which engine and which controller node produced the row
INPROCESS_ENGINE = {"engine": "inprocess"}  # campaign.yaml's engine of the local and Dask engines


def provenance(argv=None) -> dict:
    """Versions, git commit and command line of this process."""
    import numba
    import pyarrow
    import scipy
    root = Path(__file__).resolve().parents[3]
    commit, dirty = "unknown", None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip() or "unknown"
        dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {"rvd": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__, "pyarrow": pyarrow.__version__,
            "platform": platform.platform(), "git_commit": commit, "git_dirty": dirty,
            "command": " ".join(sys.argv if argv is None else argv),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


class CampaignStore:
    """One campaign directory (see the module doc)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    # --- set-up -----------------------------------------------------------------------------
    def exists(self) -> bool:
        return (self.path / "campaign.yaml").exists()

    def create(self, camp: Campaign, runs: int, argv=None, engine: dict | None = None) -> None:
        """A new campaign directory; ConfigError if DIR already holds something.

        ``engine``: what produces the rows (``{"engine": "dds", "controller": ...}``; default in process),
        kept in campaign.yaml so that ``--resume`` goes on with the same one."""
        if self.path.exists() and any(self.path.iterdir()):
            what = "a campaign" if self.exists() else "files"
            raise ConfigError(f"{self.path}: already holds {what} (--resume finishes a campaign; "
                              "give a new --out for a new one)")
        self.path.mkdir(parents=True, exist_ok=True)
        doc = {"campaign": camp.raw, "runs": runs, "engine": dict(engine or INPROCESS_ENGINE),
               "provenance": provenance(argv)}
        (self.path / "campaign.yaml").write_text(dumps(doc))
        (self.path / "runs.jsonl").write_text("")
        T = camp.scenario["timing"]["control_period_s"]
        m = samples_per_run(camp)
        arr = np.lib.format.open_memmap(self.path / "series.npy", mode="w+", dtype=np.float64,
                                        shape=(runs, len(camp.series), m))
        arr[:] = np.nan
        arr.flush()
        del arr
        every = int(round(camp.retain_period_s / T))
        (self.path / "series.json").write_text(json.dumps(
            {"series": list(camp.series), "t_s": [round(j * every * T, 9) for j in range(m)]}) + "\n")

    def load(self) -> tuple[Campaign, int, dict]:
        """(campaign, runs, stored document) of an existing directory."""
        if not self.exists():
            raise ConfigError(f"{self.path}: not a campaign directory (no campaign.yaml)")
        try:
            doc = load_yaml(self.path / "campaign.yaml")
        except YamlError as exc:
            raise ConfigError(str(exc)) from None
        if not isinstance(doc, dict) or not {"campaign", "runs"} <= set(doc):
            raise ConfigError(f"{self.path}/campaign.yaml: not written by rvd-mc (no campaign and runs)")
        return (
            parse_campaign(doc["campaign"], self.path, str(self.path / "campaign.yaml")),
            int(doc["runs"]),
            doc,
        )

    # --- rows -------------------------------------------------------------------------------
    def done(self) -> dict[int, dict]:
        """The rows of the journal by run index (a torn last line, from a crash, is ignored)."""
        rows: dict[int, dict] = {}
        p = self.path / "runs.jsonl"
        if not p.exists():
            return rows
        for line in p.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            rows[int(row["run"])] = row
        return rows

    def writer(self) -> "RowWriter":
        return RowWriter(self)

    def write_table(self, camp: Campaign, csv: bool = False) -> Path:
        """runs.parquet (and runs.csv) from the journal, sorted by run."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = [r for _, r in sorted(self.done().items())]
        table = pa.table(table_columns(camp, rows), schema=table_schema(camp, rows))
        pq.write_table(table, self.path / "runs.parquet.tmp")
        (self.path / "runs.parquet.tmp").replace(self.path / "runs.parquet")
        if csv or camp.csv:
            import pyarrow.csv as pcsv

            pcsv.write_csv(table, self.path / "runs.csv")
        return self.path / "runs.parquet"

    def series(self, mode: str = "r") -> np.ndarray:
        return np.load(self.path / "series.npy", mmap_mode=mode)

    def series_info(self) -> dict:
        return json.loads((self.path / "series.json").read_text())

    def add_session(self, wall_s: float, runs: int) -> None:
        p = self.path / "sessions.json"
        sessions = json.loads(p.read_text()) if p.exists() else []
        sessions.append({"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "wall_s": wall_s, "runs": runs})
        p.write_text(json.dumps(sessions, indent=1) + "\n")

    def engine(self) -> dict:
        """The engine the campaign was started with (campaign.yaml; in process for directories from before)."""
        _, _, doc = self.load()
        return dict(doc.get("engine") or INPROCESS_ENGINE)

    def wall_s(self) -> float:
        p = self.path / "sessions.json"
        return float(sum(s["wall_s"] for s in json.loads(p.read_text()))) if p.exists() else 0.0


class RowWriter:
    """Appends finished runs: the series into series.npy, then the row into the journal (flushed)."""

    def __init__(self, store: CampaignStore):
        self._series = store.series("r+")
        self._journal = open(store.path / "runs.jsonl", "a", encoding="utf-8")

    def add(self, res: RunResult) -> None:
        if res.series is not None:
            self._series[res.index] = res.series
        self._journal.write(json.dumps(_jsonable(res.row), allow_nan=False) + "\n")
        self._journal.flush()

    def close(self) -> None:
        self._series.flush()
        self._journal.close()


def _jsonable(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def column_order(camp: Campaign, rows) -> list[str]:
    params = camp.param_columns() + (["estimator.seed"] if camp.seeds_estimator() else [])
    return ["run", "status", "reason"] + params + metric_columns() + list(COUNTERS) + list(ORIGIN) + ["wall_s"]


def table_schema(camp: Campaign, rows):
    """Arrow types: metrics and wall_s float64, counters and run int64, text for status and reason."""
    import pyarrow as pa

    fields = []
    for c in column_order(camp, rows):
        if c == "run" or c in COUNTERS or c == "estimator.seed":
            t = pa.int64()
        elif c in ("status", "reason") or c in ORIGIN:
            t = pa.string()
        elif c in metric_columns() or c == "wall_s":
            t = pa.float64()
        else:
            vals = [r.get(c) for r in rows if r.get(c) is not None]
            t = (
                pa.string()
                if vals and isinstance(vals[0], str)
                else pa.int64()
                if vals and all(isinstance(v, int) for v in vals)
                else pa.float64()
            )
        fields.append(pa.field(c, t))
    return pa.schema(fields)


def table_columns(camp: Campaign, rows) -> dict[str, list]:
    return {c: [r.get(c) for r in rows] for c in column_order(camp, rows)}
