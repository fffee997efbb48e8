"""The fleet link: the station's view of its vehicles (``types``) and its MAVSDK 4 implementation.

``types`` (the ``FleetLink`` protocol and its value types), ``base``, ``telemetry`` and ``urls`` import no mavsdk;
only the ``mavsdk_*`` modules do. Names load when first used, so ``groundstation check`` and the mission schema
never import mavsdk.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from groundstation.link.urls import ConnectionUrl, parse_connection

if TYPE_CHECKING:
    from groundstation.link.mavsdk_fleet import MavsdkFleetLink
    from groundstation.link.types import FleetLink, LinkFactory, VehicleLinkSpec, VehicleTelemetry

_LAZY = {
    "FleetLink": "groundstation.link.types",
    "LinkFactory": "groundstation.link.types",
    "VehicleLinkSpec": "groundstation.link.types",
    "VehicleTelemetry": "groundstation.link.types",
    "MavsdkFleetLink": "groundstation.link.mavsdk_fleet",
}

__all__ = ["ConnectionUrl", "FleetLink", "LinkFactory", "MavsdkFleetLink", "VehicleLinkSpec", "VehicleTelemetry",
           "parse_connection"]  # fmt: skip


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
