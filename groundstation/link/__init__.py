"""The MAVSDK 4 fleet link: the only package that imports ``mavsdk``.

``urls`` (connection URL parsing) does not need mavsdk, so the fleet and telemetry modules load only when one of
their names is first used: ``groundstation check`` and the mission schema never import mavsdk.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from groundstation.link.urls import ConnectionUrl, parse_connection

if TYPE_CHECKING:
    from groundstation.link.fleet import FleetLink, VehicleLinkSpec
    from groundstation.link.telemetry import VehicleTelemetry

_LAZY = {
    "FleetLink": "groundstation.link.fleet",
    "VehicleLinkSpec": "groundstation.link.fleet",
    "VehicleTelemetry": "groundstation.link.telemetry",
}

__all__ = ["ConnectionUrl", "FleetLink", "VehicleLinkSpec", "VehicleTelemetry", "parse_connection"]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
