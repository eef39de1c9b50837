"""Which process a node's status comes from: ``host:pid`` (a restarted node is another instance)."""
from __future__ import annotations

import os
import socket


def process_instance() -> str:
    """``<host>:<pid>`` of the calling process (computed per call: a fork is another process)."""
    return f"{socket.gethostname()}:{os.getpid()}"
