"""One sampled run, as the in-process loop, a node's results or a bag gives it (no controller import)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RunSeries:
    """One run sampled at the control period.

    t (K+1,) [s]; x (K+1, 12) relative state [r, sigma, v, omega] (pursuer_body components);
    u (K, 6) wrench [f (N), tau (N m)] held over [t_k, t_k+1); h (K,) switching value (NaN where
    the controller has none); diag (K, len(diag_fields)) controller diagnostics by name
    (optional: the names travel with the data, e.g. the keys of ``/rvd/controller/status``).
    ``diverged``: why the run was ended early (``rvd.sim.safety.divergence_reason``), the last sample
    being that state.
    """
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    h: np.ndarray
    label: str = ""
    diag: np.ndarray | None = None
    diag_fields: tuple = ()
    meta: dict = field(default_factory=dict)
    diverged: str | None = None

    @property
    def diverged_at_s(self) -> float | None:
        """The time of the diverged state (the last sample), None for a run that did not diverge."""
        return float(self.t[-1]) if self.diverged else None

    def metrics(self, coverage=None) -> dict:
        """:func:`rvd.sim.metrics.compute_metrics` of this run (divergence included); ``coverage``: its c_k
        (:func:`rvd.sim.metrics.network_coverage`), or None."""
        from rvd.sim.metrics import compute_metrics
        return compute_metrics(self.t, self.x, self.u, self.h, diverged_at_s=self.diverged_at_s, coverage=coverage)
