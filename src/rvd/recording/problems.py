"""What is wrong with a bag: one named problem per finding, each saying where and what was expected."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class Problem:
    """One finding of a bag check or scan.

    ``code`` names the kind (``chunk_crc``, ``truncated``, ``statistics``, ``metadata_yaml_count``
    ...; see ``docs/recordings.md``); ``text`` is one line for a person, naming the file, the
    offset, the record, the topic and what was expected against what was found.
    """

    code: str
    text: str
    file: str = ""
    offset: int | None = None
    record: str = ""
    topic: str = ""
    expected: Any = None
    found: Any = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``expected``/``found`` as given, which are plain values)."""
        return asdict(self)


def hex32(value: int) -> str:
    """A CRC as the 8-digit hex MCAP tools print."""
    return f"0x{value:08x}"


__all__ = ["Problem", "hex32"]
