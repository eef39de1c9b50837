"""One run of the plant over its K control steps, without ROS: what ``plant_sim`` keeps and writes.

:class:`PlantRun` holds the true plant (:class:`rvd.dynamics.plant.Plant`), the command rules
(:class:`rvd.sim.arbiter.CommandArbiter`), the state at every stamp, the per-step records (cycle
time, realtime tick period), the controller's step statuses (h and compute time, one per stamp;
refusals per reason) and the divergence check; :meth:`PlantRun.results` is the results file of
docs/interfaces.md ("Results file"), :func:`write_results` writes it atomically, to a fallback
directory when the target refuses. The node adds the wire, the timers and the start-up.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

from rvd.base.refusals import Refusals
from rvd.dynamics.plant import Plant
from rvd.params.scenario import ConfigError, ScenarioConfig
from rvd.sim.arbiter import CommandArbiter
from rvd.sim.safety import divergence_reason
from rvd.sim.stepping import check_lag, lag_steps
from rvd.wire.names import seconds_to_ns


class PlantRun:
    """The K steps of one run: ``advance`` integrates step k with the wrench the arbiter decided.

    ``mode``, ``timeout_policy``, ``watchdog_periods``: the arbiter's; ``command_lag_s``: the
    estimator's delay (whole periods, rounded up; fewer than K).
    """

    def __init__(self, cfg: ScenarioConfig, *, mode: str = "lockstep", command_lag_s: float = 0.0,
                 timeout_policy: str = "hold_last", watchdog_periods: int = 5):
        self.cfg = cfg
        self.T = cfg.timing.control_period_s
        self.T_ns = seconds_to_ns(self.T)
        self.K = K = cfg.timing.steps
        try:                                             # D: wrenches stamped t_k - D T .. t_k serve step k
            lag = check_lag(lag_steps(command_lag_s, self.T), K, command_lag_s)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.arbiter = CommandArbiter(K, self.T_ns, mode=mode, lag_steps=lag, timeout_policy=timeout_policy,
                                      watchdog_periods=watchdog_periods, limits=cfg.actuator.limits())
        self.plant = Plant(cfg)
        self.plant.substeps(self.T)
        self.plant.step(np.zeros(6), self.T)             # compile / load the numba kernels now
        self.plant.reset()
        self.k = 0
        self.x_log = np.full((K + 1, 12), np.nan)
        self.x_log[0] = self.plant.x
        self.cycle_ns = np.full(K, -1, dtype=np.int64)   # wall time from publishing step k to its wrench
        self.period_s = np.full(K, np.nan)               # realtime: wall interval of the tick ending the step
        self.h = np.full(K + 1, np.nan)                  # from the controller's step statuses, by stamp
        self.compute_s = np.full(K + 1, np.nan)
        self.status_seen = np.zeros(K + 1, dtype=bool)
        self.status_refusals = Refusals()
        self.statuses_received = 0
        self.statuses_repeated = 0                       # the same status of a stamp again
        self.diverged = ""

    @property
    def t_ns(self) -> int:
        """The stamp of the current step, t_k [ns]."""
        return self.k * self.T_ns

    @property
    def done(self) -> bool:
        return self.k >= self.K

    def advance(self, u) -> str:
        """Integrate [t_k, t_k+1) holding ``u`` (already clipped by the arbiter); the divergence reason or ''."""
        self.plant.step(u, self.T)
        self.k += 1
        self.x_log[self.k] = self.plant.x
        self.diverged = divergence_reason(self.plant.x, self.cfg.divergence) or ""
        return self.diverged

    # --- the controller's step statuses ------------------------------------------------------
    def take_status(self, stamp_ns: int, values: dict) -> str | None:
        """Record h and the compute time of a step status; the refusal reason (counted) or None.

        One status per stamp: the first counts, another with another h is a ``conflict``; a
        stamp that is no step's is ``off_grid``, one of a step not reached yet ``future``.
        """
        reason = self._status_refusal(stamp_ns, values)
        if reason is None:
            return None
        if reason != "repeat":
            self.status_refusals.count(reason)
            return reason
        self.statuses_repeated += 1
        return None

    def _status_refusal(self, stamp_ns: int, values: dict) -> str | None:
        i, rem = divmod(int(stamp_ns), self.T_ns)
        if rem or not 0 <= i <= self.K:
            return "off_grid"
        if i > self.k:
            return "future"
        try:
            h = float(values["h"])
            c = float(values.get("compute_time_s", "nan"))
        except ValueError:
            return "bad_value"
        if not (math.isnan(h) or 0.0 <= h <= 1.0):
            return "out_of_range"
        if self.status_seen[i]:
            same = h == self.h[i] or (math.isnan(h) and math.isnan(self.h[i]))
            return "repeat" if same else "conflict"
        self.h[i], self.compute_s[i] = h, c
        self.status_seen[i] = True
        self.statuses_received += 1
        return None

    def statuses_complete(self) -> bool:
        """Every step done so far has its status (or the controller sends none at all)."""
        return self.statuses_received == 0 or bool(self.status_seen[:self.k].all())

    # --- the results ---------------------------------------------------------------------------
    def results(self) -> dict:
        """The run so far: t (n+1,), x (n+1, 12), u (n, 6), h (n,) and the per-step records of n steps."""
        n, a = self.k, self.arbiter
        out = dict(t=np.arange(n + 1) * self.T_ns / 1e9, x=self.x_log[:n + 1], u=a.applied[:n], h=self.h[:n],
                   compute_time_s=self.compute_s[:n], cycle_s=self.cycle_ns[:n] / 1e9, command_state=a.state[:n],
                   command_received=a.received[:n], period_s=self.period_s[:n], steps=n, steps_planned=self.K,
                   complete=n == self.K, timeout_policy=a.policy, control_period_s=self.T,
                   diverged=self.diverged, diverged_at_s=n * self.T_ns / 1e9 if self.diverged else float("nan"),
                   statuses_received=self.statuses_received, statuses_repeated=self.statuses_repeated,
                   scenario_yaml=self.cfg.to_yaml())
        out.update(a.values())
        out.update(self.status_refusals.values("refused_status_"))
        return out


def save_npz(path: Path, data: dict) -> None:
    """Write an .npz atomically (a temporary file in the same directory, then a rename; removed on failure)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.part")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_results(data: dict, target: Path, fallback_dir: Path | None = None) -> tuple[Path | None, list[str]]:
    """``data`` to ``target``, else (a full or read-only disk) into ``fallback_dir`` (default: the
    system's temporary directory). (the path written or None, the errors met on the way)."""
    fallback = Path(fallback_dir or tempfile.gettempdir()) / f"plant_results_{os.getpid()}.npz"
    errors = []
    for path in (Path(os.path.abspath(target)), fallback):
        try:
            save_npz(path, data)
        except OSError as exc:
            errors.append(f"cannot write the results to {path}: {exc.strerror or exc}")
            continue
        return path, errors
    return None, errors
