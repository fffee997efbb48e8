"""The MAVSDK 4 fleet link: the only package that imports ``mavsdk``."""

from groundstation.link.fleet import FleetLink, VehicleLinkSpec
from groundstation.link.telemetry import VehicleTelemetry
from groundstation.link.urls import ConnectionUrl, parse_connection

__all__ = ["ConnectionUrl", "FleetLink", "VehicleLinkSpec", "VehicleTelemetry", "parse_connection"]
