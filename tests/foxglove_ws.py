"""A Foxglove WebSocket protocol client for tests and benchmark (``websockets``, foxglove.sdk.v1).

It speaks what the Foxglove app speaks: reads ``serverInfo`` and ``advertise``, sends
``subscribe`` for the channels of chosen topics, and collects the binary ``message data``
frames (opcode 1: subscription id u32, log time u64, payload) and ``time`` frames (opcode 2).
:func:`decoders` builds a CDR decoder per channel from the *advertised* ros2msg schema with
mcap_ros2's reader (independent of rvd's codec).
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time

SUBPROTOCOL = "foxglove.sdk.v1"


def wait_for_port(port: int, timeout_s: float, host: str = "127.0.0.1", alive=lambda: True) -> None:
    """Until host:port accepts TCP connections (AssertionError after timeout_s, or once not alive())."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return
        except OSError:
            assert alive(), "the process serving the port exited"
            assert time.monotonic() < deadline, f"nothing listens on {host}:{port} after {timeout_s} s"
            time.sleep(0.1)


def decoders(channels: dict) -> dict:
    """{channel id: decode(bytes) -> message} from the advertised schemas (mcap_ros2, ros2msg)."""
    from mcap_ros2._dynamic import generate_dynamic

    out = {}
    for ch in channels.values():
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
        out[ch["id"]] = generate_dynamic(ch["schemaName"], ch["schema"])[ch["schemaName"]]
    return out


async def session(port: int, topics, duration_s: float, *, until=None, host: str = "127.0.0.1") -> dict:
    """Connect, subscribe to ``topics`` (None: all advertised), collect for duration_s (or until ``until()``).

    Returns {'server_info', 'channels' {id: advertised channel}, 'messages' [(topic, log_time, payload)],
    'times' [ns], 'statuses' [status ops]}.
    """
    import websockets

    out = {"channels": {}, "messages": [], "times": [], "statuses": []}
    async with websockets.connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        out["server_info"] = json.loads(await ws.recv())
        by_sub = {}
        deadline = time.monotonic() + duration_s
        subscribed = False
        while time.monotonic() < deadline and not (until and until()):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.2)
            except asyncio.TimeoutError:
                frame = None
            except websockets.ConnectionClosed:
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        out["channels"][ch["id"]] = ch
                elif op["op"] == "status":
                    out["statuses"].append(op)
            elif isinstance(frame, bytes) and frame[:1] == b"\x01":
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                out["messages"].append((by_sub[sub_id], log_time, frame[13:]))
            elif isinstance(frame, bytes) and frame[:1] == b"\x02":
                out["times"].append(struct.unpack_from("<Q", frame, 1)[0])
            if not subscribed and out["channels"]:
                subs = [
                    {"id": i, "channelId": ch["id"]}
                    for i, ch in enumerate(out["channels"].values())
                    if topics is None or ch["topic"] in topics
                ]
                by_sub = {s["id"]: out["channels"][s["channelId"]]["topic"] for s in subs}
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                subscribed = True
    return out


def collect(port: int, topics, duration_s: float, **kw) -> dict:
    return asyncio.run(session(port, topics, duration_s, **kw))


async def hostile(port: int, host: str = "127.0.0.1") -> list[str]:
    """What a broken or malicious client does: garbage frames, a bad handshake, a client that vanishes."""
    import websockets

    done = []
    async with websockets.connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL]) as ws:
        await ws.recv()
        for frame in (
            "not json {{",
            json.dumps({"op": "subscribe", "subscriptions": [{"id": "x"}]}),
            b"\x99garbage",
            b"",
            json.dumps({"op": "unsubscribe", "subscriptionIds": [12345]}),
        ):
            await ws.send(frame)
        done.append("garbage")
    r, w = await asyncio.open_connection(host, port)  # not even HTTP
    w.write(b"\x16\x03\x01\x00\xff" + bytes(range(256)) + b"\r\n\r\n")
    await w.drain()
    w.close()
    done.append("bad handshake")
    ws = await websockets.connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL])
    await ws.recv()
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 1}]}))
    ws.transport.abort()  # vanishes: no close frame
    done.append("vanished")
    return done
