"""Writing a result file (JSON) where a full or read-only disk is a message, never a traceback."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def write_json(path: Path, data, what: str = "metrics") -> bool:
    """Write JSON (parents created); False with a message on the console when the disk refuses."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=2) + "\n")
        return True
    except OSError as exc:
        print(f"cannot write the {what} to {path}: {exc.strerror or exc}", file=sys.stderr)
        return False
