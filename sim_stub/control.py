"""Control channel of an emulator process: JSON lines over loopback TCP.

Request: {"op": "truth"} | {"op": "inject", "system_id": 2, "fault": "link_down", "params": {...}}
| {"op": "set_param", "system_id": 1, "name": "COM_OBL_RC_ACT", "value": 4} | {"op": "statistics"}
| {"op": "reset_statistics"} | {"op": "events"}. Reply: {"ok": true, "result": ...} or {"ok": false, "error": "..."}.
"""

from __future__ import annotations

import asyncio
import json
import socket
from typing import Any

from sim_stub.swarm import SwarmEngine


def dispatch(engine: SwarmEngine, request: dict[str, Any]) -> Any:
    """Run one control request on the engine (in its loop thread); ValueError/KeyError for bad requests."""
    op = request["op"]
    if op == "truth":
        return [t.to_dict() for t in engine.truth()]
    if op == "inject":
        engine.inject(int(request["system_id"]), str(request["fault"]), **request.get("params", {}))
        return None
    if op == "set_param":
        engine.set_param(int(request["system_id"]), str(request["name"]), request["value"])
        return None
    if op == "statistics":
        return engine.statistics()
    if op == "reset_statistics":
        engine.reset_statistics()
        return None
    if op == "events":
        return list(engine.events)
    raise ValueError(f"unknown op {op!r}")


async def serve(engine: SwarmEngine, port: int) -> asyncio.Server:
    """Start the control server on 127.0.0.1:port (0 = any free port)."""

    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    reply = {"ok": True, "result": dispatch(engine, json.loads(line))}
                except (ValueError, KeyError, TypeError) as exc:
                    reply = {"ok": False, "error": str(exc)}
                writer.write((json.dumps(reply) + "\n").encode())
                await writer.drain()
        except ConnectionError:
            pass
        finally:
            writer.close()

    return await asyncio.start_server(client, "127.0.0.1", port, reuse_address=False)


class ControlClient:
    """Blocking client of the control channel."""

    def __init__(self, port: int, timeout_s: float = 10.0) -> None:
        self._sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        self._file = self._sock.makefile("rwb")

    def call(self, op: str, **fields: Any) -> Any:
        """Send one request; return its result or raise ValueError with the emulator's error."""
        self._file.write((json.dumps({"op": op, **fields}) + "\n").encode())
        self._file.flush()
        line = self._file.readline()
        if not line:
            raise ConnectionError("emulator control channel closed")
        reply = json.loads(line)
        if not reply["ok"]:
            raise ValueError(reply["error"])
        return reply["result"]

    def close(self) -> None:
        self._file.close()
        self._sock.close()
