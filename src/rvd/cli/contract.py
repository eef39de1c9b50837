"""The interface contract written into the docs from the code's own tables: ``python -m rvd.cli.contract``.

    python -m rvd.cli.contract --check     exit 1 (and the first difference) when a doc differs
    python -m rvd.cli.contract --write     rewrite the generated parts of the docs

Each generated part of a page sits between ``<!-- BEGIN GENERATED name -->`` and
``<!-- END GENERATED name -->``. The parts: every node's
parameter table and the scenario's (:mod:`rvd.params.nodes`, :mod:`rvd.params.scenario`, with
the rules of :mod:`rvd.params.rules`), the keys of every status topic, of the results file and
of ``run.json`` (:mod:`rvd.base.keys` tables beside the code that writes them), the exit codes,
the metrics and their definitions, and the plant's state machine. tests/test_contract.py runs
``--check`` and checks that a real run writes no key these tables do not list.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path
from typing import get_type_hints

from rvd.base import exitcodes
from rvd.params.nodes import COMMON_PARAMETERS, NODE_PARAMETERS
from rvd.params.rules import rule_of
from rvd.params.scenario import ScenarioConfig
from rvd.recording.run_info import RECORDER_STATUS_KEYS
from rvd.sim import plant_phases
from rvd.sim.controller_session import COUNTERS_STATUS_KEYS, STEP_STATUS_KEYS
from rvd.sim.estimator import ESTIMATOR_STATUS_KEYS
from rvd.sim.metrics import METRIC_DEFINITIONS
from rvd.sim.plant_session import PLANT_STATUS_KEYS, RESULTS_KEYS
from rvd.system.launcher import RUN_JSON_KEYS

DOCS = Path(__file__).resolve().parents[3] / "docs"
_BLOCK = re.compile(r"(<!-- BEGIN GENERATED (\S+) -->\n)(.*?)(<!-- END GENERATED \2 -->)", re.S)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'`"{v}"`' if v else '`""`'
    if isinstance(v, float):
        return f"`{v:g}`"
    return f"`{v}`"


def _parameter_table(table: dict) -> str:
    lines = ["| parameter | default | value | meaning |", "|---|---|---|---|"]
    for name, spec in table.items():
        lines.append(f"| `{name}` | {_value(spec.default)} | {spec.rule.describe()} | {spec.description} |")
    return "\n".join(lines)


def scenario_parameters() -> str:
    """Every ``scenario.*`` parameter: default and rule, by group (the group's docstring)."""
    cfg = ScenarioConfig()
    out = []
    for group in dataclasses.fields(ScenarioConfig):
        sub = getattr(cfg, group.name)
        hints = get_type_hints(type(sub))
        doc = " ".join((type(sub).__doc__ or "").split())
        out.append(f"**`scenario.{group.name}`**: {doc}\n")
        out.append("| parameter | default | value |\n|---|---|---|")
        for f in dataclasses.fields(sub):
            out.append(f"| `scenario.{group.name}.{f.name}` | {_value(getattr(sub, f.name))} | "
                       f"{rule_of(f, hints[f.name]).describe()} |")
        out.append("")
    return "\n".join(out).rstrip()


def exit_codes() -> str:
    lines = ["| code | name | meaning |", "|---|---|---|"]
    for code, name in exitcodes.NAMES.items():
        lines.append(f"| {code} | `{name}` | {exitcodes.MEANINGS[code]} |")
    return "\n".join(lines)


def metrics_table() -> str:
    lines = ["| metric | definition |", "|---|---|"]
    for key, text in METRIC_DEFINITIONS.items():
        lines.append(f"| `{key}` | {text} |")
    return "\n".join(lines)


#: name -> the generated text of that block
BLOCKS = {
    "plant-status-keys": PLANT_STATUS_KEYS.markdown,
    "controller-step-keys": STEP_STATUS_KEYS.markdown,
    "controller-counter-keys": COUNTERS_STATUS_KEYS.markdown,
    "estimator-status-keys": ESTIMATOR_STATUS_KEYS.markdown,
    "recorder-status-keys": RECORDER_STATUS_KEYS.markdown,
    "results-keys": RESULTS_KEYS.markdown,
    "run-json-keys": RUN_JSON_KEYS.markdown,
    "exit-codes": exit_codes,
    "metrics": metrics_table,
    "plant-phases": lambda: "```mermaid\n" + plant_phases.mermaid() + "\n```",
    "parameters-common": lambda: _parameter_table(COMMON_PARAMETERS),
    **{f"parameters-{node}": (lambda t=table: _parameter_table(t)) for node, table in NODE_PARAMETERS.items()},
    "scenario-parameters": scenario_parameters,
}


def render(text: str) -> str:
    """``text`` with every generated block replaced by what the code gives now."""
    def fill(m):
        name = m.group(2)
        if name not in BLOCKS:
            raise KeyError(f"unknown generated block {name!r}")
        return m.group(1) + BLOCKS[name]() + "\n" + m.group(4)
    return _BLOCK.sub(fill, text)


def expected(docs: Path = DOCS) -> dict[Path, str]:
    """{page: its text as the code makes it} for every page with a generated part."""
    out = {}
    for page in sorted(docs.glob("*.md")):
        text = page.read_text()
        if "<!-- BEGIN GENERATED" in text:
            out[page] = render(text)
    return out


def blocks_used(docs: Path = DOCS) -> set[str]:
    return {m.group(2) for page in docs.glob("*.md") for m in _BLOCK.finditer(page.read_text())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rvd.cli.contract", description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the generated parts of the docs")
    ap.add_argument("--check", action="store_true", help="exit 1 when a doc differs from the code (default)")
    args = ap.parse_args(argv)
    differ = []
    for page, text in expected().items():
        old = page.read_text() if page.exists() else ""
        if old != text:
            differ.append(page)
            if args.write:
                page.write_text(text)
    missing = set(BLOCKS) - blocks_used()
    if missing:
        print(f"contract: no page holds the generated block(s) {sorted(missing)}", file=sys.stderr)
        return exitcodes.FAILURE
    if differ and not args.write:
        print("contract: these docs differ from the code: " + ", ".join(p.name for p in differ)
              + " (python -m rvd.cli.contract --write)", file=sys.stderr)
        return exitcodes.FAILURE
    for p in differ:
        print(f"contract: wrote {p}")
    return exitcodes.OK


if __name__ == "__main__":
    sys.exit(main())
