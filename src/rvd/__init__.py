"""Robust adaptive backstepping RBFNN control for spacecraft rendezvous and docking (ROS-free).

The library is layered (docs/architecture.md); the names most scripts need are also here, loaded
on first use: ``rvd.ScenarioConfig``, ``rvd.load_scenario``, ``rvd.run_closed_loop``,
``rvd.run_compiled``, ``rvd.compute_metrics``, ``rvd.load_run``.
"""
__version__ = "0.1.0"

from rvd.base import numba_cache as _numba_cache  # noqa: E402 - before any kernel is compiled or loaded

_numba_cache.configure()

_PUBLIC = {
    "ScenarioConfig": "rvd.params.scenario",
    "load_scenario": "rvd.params.scenario",
    "ConfigError": "rvd.params.rules",
    "run_closed_loop": "rvd.sim.closed_loop",
    "run_compiled": "rvd.sim.compiled",
    "compute_metrics": "rvd.sim.metrics",
    "load_run": "rvd.recording.runs",
}


def __getattr__(name):
    if name in _PUBLIC:
        import importlib
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'rvd' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_PUBLIC])
