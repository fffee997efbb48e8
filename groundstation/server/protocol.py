"""The control protocol between a station process and its clients: JSON lines over a local stream socket.

Every message is one JSON object on one line with ``"v": VERSION`` and a ``"type"``:

* client -> station ``attach`` (``rate_hz``: how often it wants snapshots), then any number of ``command``
  (``id``, ``name``: a :data:`COMMAND_METHODS` name, ``args``: its keyword arguments);
* station -> client ``hello`` (``mission``, ``pid``, ``events``: the whole event history), then ``snapshot`` at
  the client's rate (``snapshot`` without its events, ``events``: those since the last message, ``checks``: what
  ``Station.check`` says of every command for the fleet and of the :data:`PER_VEHICLE` ones for each vehicle),
  and ``result`` per command
  (``id``, ``ok``, ``reason`` when refused, ``error`` when it failed otherwise).

A message of another version is refused with an ``error`` message and the connection closed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from typing import Any

from groundstation.engine.commands import Command
from groundstation.engine.state import (
    Event,
    LinkStatus,
    LoopStatistics,
    Obstacle,
    Role,
    StationSnapshot,
    VehicleSnapshot,
)

VERSION = 1
MAX_LINE_BYTES = 4 * 1024 * 1024  # a snapshot of a large fleet with its events stays far below
# Station coroutine methods a client may call, and the keyword arguments each takes (the engine's commands).
COMMAND_METHODS: dict[str, tuple[str, ...]] = {c.method: c.args for c in Command}
# Commands a snapshot message says the availability of for each vehicle (the fleet's answer stands for the rest);
# the ``checks`` keys are the commands' values (``check_key``).
PER_VEHICLE = tuple(c for c in Command if c.per_vehicle)


class ProtocolError(Exception):
    """A message that is not this protocol (bad JSON, another version, an unknown type)."""


def encode(message_type: str, **fields: Any) -> bytes:
    """One message as a JSON line."""
    return json.dumps({"v": VERSION, "type": message_type, **fields}, separators=(",", ":")).encode() + b"\n"


def decode(line: bytes) -> dict[str, Any]:
    """One JSON line as a message of this version; ProtocolError otherwise."""
    try:
        message = json.loads(line)
    except ValueError as exc:
        raise ProtocolError(f"not JSON: {exc}") from None
    if not isinstance(message, dict) or "type" not in message:
        raise ProtocolError("not a message (a JSON object with a type)")
    if message.get("v") != VERSION:
        raise ProtocolError(f"protocol version {message.get('v')!r}, this side speaks {VERSION}")
    return message


def check_key(command: str, system_id: int | None) -> str:
    """Key of one ``Station.check`` answer in a snapshot message: ``hold`` (fleet) or ``hold@3``."""
    return command if system_id is None else f"{command}@{system_id}"


def event_to_wire(event: Event) -> dict[str, Any]:
    return asdict(event)


def event_from_wire(data: dict[str, Any]) -> Event:
    return Event(**data)


def snapshot_to_wire(snapshot: StationSnapshot) -> dict[str, Any]:
    """The snapshot as JSON-able data, without its events (they travel once each, as ``events``)."""
    data = {f.name: getattr(snapshot, f.name) for f in fields(snapshot) if f.name != "events"}  # shallow: fast
    data["vehicles"] = [{f.name: getattr(v, f.name) for f in fields(v)} | {"role": v.role.value, "link": v.link.value}
                        for v in snapshot.vehicles]  # fmt: skip
    data["obstacles"] = [asdict(o) for o in snapshot.obstacles]
    data["loop"] = asdict(snapshot.loop)
    return data


def _tuple(value: Any) -> Any:
    """JSON lists back into the tuples the snapshot types hold (nested)."""
    return tuple(_tuple(v) for v in value) if isinstance(value, list) else value


def snapshot_from_wire(data: dict[str, Any], events: tuple[Event, ...]) -> StationSnapshot:
    """The inverse of :func:`snapshot_to_wire`, with the client's event history."""
    fields = {k: _tuple(v) for k, v in data.items() if k not in ("vehicles", "obstacles", "loop")}
    vehicles = tuple(
        VehicleSnapshot(**{**{k: _tuple(v) for k, v in vehicle.items()},
                           "role": Role(vehicle["role"]), "link": LinkStatus(vehicle["link"])})
        for vehicle in data["vehicles"]
    )  # fmt: skip
    return StationSnapshot(
        **fields,
        vehicles=vehicles,
        obstacles=tuple(Obstacle(**o) for o in data["obstacles"]),
        loop=LoopStatistics(**data["loop"]),
        events=events,
    )
