"""What a scenario will cost before it runs: memory and compute time, refused above sane limits.

A scenario file can ask for a run no one wants (``network.nodes: 1000000``,
``timing.plant_step_s: 1e-9``, ``duration_s: 1e9``): without a look ahead that is a silent
hang or a machine out of memory. :func:`estimate` puts numbers on it from the costs measured
on the project's 2-core machine (docs/benchmarks.md; deliberately rounded up), :func:`check`
refuses what exceeds :data:`MAX_BYTES` or :data:`MAX_SECONDS` with those numbers in the
message. Every entry point (``rvd-sim``, the launcher, the nodes, ``rvd-mc``) calls it once.
"""
from __future__ import annotations

from dataclasses import dataclass

from rvd.params.scenario import ConfigError, ScenarioConfig

MAX_BYTES = 4 * 1024 ** 3            # [B] memory one run may take
MAX_SECONDS = 3600.0                 # [s] compute time one in-process run may take

# Measured costs, rounded up (docs/benchmarks.md: core benchmark).
_PLANT_STEP_S = 10e-6                # one RK4 plant step of the 12-state model
_CTRL_BASE_S = 5e-6                  # one controller evaluation without the network
_CTRL_NODE_S = 0.1e-6                # ... per RBF node
_BUILD_PAIR_S = 10e-9                # building the network: the nearest-neighbour spread is O(nodes^2) in 13-D
_BYTES_PER_STEP = 600                # [B] the sampled series of one control step (state, wrench, diagnostics, logs)
_BYTES_PER_NODE = 400                # [B] centres, weights, held inputs, tree per RBF node


@dataclass(frozen=True)
class Budget:
    """The estimated cost of one run of a scenario."""
    steps: int                      # control steps
    plant_steps: int                # RK4 steps
    nodes: int                      # RBF nodes
    bytes: float                    # [B]
    seconds: float                  # [s] in-process compute time

    def describe(self) -> str:
        return (f"{self.steps:,} control steps, {self.plant_steps:,} plant steps, {self.nodes:,} RBF nodes: "
                f"about {_size(self.bytes)} of memory and {_duration(self.seconds)} of computing")


def estimate(cfg: ScenarioConfig) -> Budget:
    """Memory and compute time of one run of ``cfg`` (orders of magnitude, not promises)."""
    tm = cfg.timing
    steps = max(1, tm.steps)
    per_period = max(1, int(round(tm.control_period_s / tm.plant_step_s)))
    plant_steps = steps * per_period
    nodes = int(cfg.network.nodes)
    seconds = (plant_steps * _PLANT_STEP_S + steps * (_CTRL_BASE_S + nodes * _CTRL_NODE_S)
               + float(nodes) ** 2 * _BUILD_PAIR_S)
    return Budget(steps=steps, plant_steps=plant_steps, nodes=nodes,
                  bytes=float(steps) * _BYTES_PER_STEP + float(nodes) * _BYTES_PER_NODE, seconds=seconds)


def check(cfg: ScenarioConfig, force: bool = False) -> Budget:
    """The estimate; ConfigError when it exceeds the limits (``force``: memory only is refused)."""
    b = estimate(cfg)
    if b.bytes > MAX_BYTES:
        raise ConfigError(f"scenario too large: {b.describe()}; at most {_size(MAX_BYTES)} per run "
                          "(shorten timing.duration_s, lengthen the steps or use fewer network.nodes)")
    if b.seconds > MAX_SECONDS and not force:
        raise ConfigError(f"scenario too long: {b.describe()}; more than {_duration(MAX_SECONDS)} "
                          "(give --force to run it anyway)")
    return b


def _size(n: float) -> str:
    for unit, scale in (("GB", 1024 ** 3), ("MB", 1024 ** 2), ("kB", 1024)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _duration(s: float) -> str:
    if s >= 86400:
        return f"{s / 86400:.3g} days"
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    if s >= 60:
        return f"{s / 60:.3g} min"
    return f"{s:.3g} s"
