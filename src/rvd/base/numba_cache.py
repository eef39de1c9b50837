"""Where numba keeps its compiled kernels: a directory named by the library's own source (ROS-free).

Numba's on-disk cache (``@njit(cache=True)``) checks only the modification time of the cached
function's own file: a kernel whose callees in other modules changed (after a ``git pull`` or a
merge) is loaded from ``__pycache__`` as it was and runs the old code, silently. Measured here: a
checkout updated by a merge flew the new ``anywhere`` variant with the old network (13.8 cm over an
orbit instead of under 1 cm) until its caches were deleted. So every cache lives under
``$XDG_CACHE_HOME/rvd/numba/<digest>`` (``~/.cache`` by default), the digest of every ``.py`` file
of the library: any change anywhere compiles afresh, and checkouts never share stale kernels.
``NUMBA_CACHE_DIR`` set by the user wins. Each set of kernels is about 6 MB; old sets can be
deleted at any time.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]          # the rvd package


def source_digest(root: Path = _ROOT) -> str:
    """The first 16 hex digits of the SHA-256 of every ``.py`` file under ``root`` (paths and bytes)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def configure() -> None:
    """Set ``NUMBA_CACHE_DIR`` for this process and its children, unless the user set it."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    path = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rvd" / "numba" / source_digest()
    try:                                                # a read-only or full home: numba's own default, never a
        path.mkdir(parents=True, exist_ok=True)         # traceback at the first kernel
        if not os.access(path, os.W_OK):
            return
    except OSError:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    config = sys.modules.get("numba.core.config")
    if config is not None:                              # numba imported before rvd: read the variable again
        config.reload_config()
