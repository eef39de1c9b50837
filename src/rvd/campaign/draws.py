"""Per-run draws: run i's parameters from (campaign seed, i) alone (NumPy ``SeedSequence``).

The generator of run i is ``PCG64(SeedSequence(seed, spawn_key=(i,)))``: independent of the worker
count, the order in which runs are computed and of ``--runs``. Dispersions are drawn in the file's
order; then, when the estimator is in use, its noise and dropout seed (a 32-bit integer of the same
stream), so that the estimator's random numbers also differ from run to run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rvd.campaign.spec import Campaign, resolve, with_values
from rvd.params.loop import LoopConfig
from rvd.params.scenario import ScenarioConfig


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` is: its parameter values by path, the scenario and loop they make."""
    index: int
    values: dict[str, Any]              # parameter path -> drawn value (estimator.seed included)
    scenario: ScenarioConfig
    loop: LoopConfig

    def columns(self) -> dict[str, Any]:
        """The drawn values as table columns (vectors as <path>_0, _1, ...)."""
        out = {}
        for path, v in self.values.items():
            if isinstance(v, list):
                out.update({f"{path}_{i}": x for i, x in enumerate(v)})
            else:
                out[path] = v
        return out

    def parameter_file(self) -> str:
        """A parameter file (``rvd-sim --config``, ``demo.sh --config``) of exactly this run."""
        text = self.scenario.to_yaml()
        if self.loop.active():
            text += self.loop.to_yaml()
        return text


def generator(seed: int, index: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(index,))))


def draw_run(camp: Campaign, index: int) -> RunDraw:
    """Run ``index`` of the campaign; ConfigError if the drawn values make an invalid scenario."""
    rng = generator(camp.seed, index)
    values: dict[str, Any] = {}
    for d in camp.dispersions:
        values[d.path] = d.dist.draw(rng, resolve(d.path, camp.scenario, camp.loop))
    if camp.seeds_estimator():
        values["estimator.seed"] = int(rng.integers(0, 2 ** 32))
    scenario, loop = with_values(camp, values)
    return RunDraw(index, values, scenario, loop)
