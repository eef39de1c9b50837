"""The live view's address: the URLs to open in Foxglove, whether its port is free (ROS-free)."""

from __future__ import annotations

import socket
from urllib.parse import quote

LOCAL_ADDRESSES = ("127.0.0.1", "localhost", "::1")


def links(address: str, port: int) -> tuple[str, str]:
    """(WebSocket URL, the Foxglove app's link opening it) of a view on ``address``:``port``."""
    host = "127.0.0.1" if address in ("0.0.0.0", "::", "") else address
    url = f"ws://{host}:{port}"
    return url, f"https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={quote(url, safe='')}"


def exposed(address: str) -> bool:
    """True when a server on ``address`` is reachable from other machines."""
    return address not in LOCAL_ADDRESSES


def port_problem(address: str, port: int) -> str | None:
    """Why a TCP server could not listen on ``address``:``port`` now (None: it can)."""
    if port == 0:
        return None
    try:
        infos = socket.getaddrinfo(address, port, type=socket.SOCK_STREAM)
    except OSError as exc:
        return f"address {address!r}: {exc.strerror or exc}"
    family, _, _, _, sockaddr = infos[0]
    s = socket.socket(family, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(sockaddr)
    except OSError as exc:
        return f"{address}:{port}: {exc.strerror or exc}"
    finally:
        s.close()
    return None
