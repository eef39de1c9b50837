"""Tables of the keys a status, a results file or a record holds, with what each means: one source
for the code that writes them, the docs that list them (generated: ``python -m rvd.cli.contract``)
and the tests that check a run writes nothing the docs do not list.

A key may be a pattern with one ``<...>`` part (``refused_commands_<reason>``); its
``values`` say what the part can be (for the docs), and :meth:`KeyTable.covers` matches any
key of that shape.
"""
from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Key:
    name: str
    meaning: str
    values: tuple = ()          # what the <...> part of a pattern can be


class KeyTable:
    """An ordered table of keys; ``title`` names what holds them."""

    def __init__(self, title: str, keys):
        self.title = title
        self.keys = tuple(keys)
        names = [k.name for k in self.keys]
        if len(set(names)) != len(names):
            raise ValueError(f"{title}: a key given twice")
        self._exact = {k.name for k in self.keys if "<" not in k.name}
        self._patterns = [re.compile("^" + re.sub(r"<[^>]+>", r"[A-Za-z0-9_]+", re.escape(k.name)
                                                  .replace(r"\<", "<").replace(r"\>", ">")) + "$")
                          for k in self.keys if "<" in k.name]

    def __iter__(self):
        return iter(self.keys)

    def names(self) -> list[str]:
        return [k.name for k in self.keys]

    def covers(self, key: str) -> bool:
        return key in self._exact or any(p.match(key) for p in self._patterns)

    def undocumented(self, keys) -> list[str]:
        """The keys of ``keys`` this table does not list."""
        return sorted(k for k in keys if not self.covers(k))

    def markdown(self) -> str:
        lines = ["| key | meaning |", "|---|---|"]
        for k in self.keys:
            extra = f" (`<...>`: {', '.join(f'`{v}`' for v in k.values)})" if k.values else ""
            lines.append(f"| `{k.name}` | {k.meaning}{extra} |")
        return "\n".join(lines)


def keys(*rows) -> list[Key]:
    """Key rows from (name, meaning) or (name, meaning, values) tuples."""
    return [Key(*r) for r in rows]
