"""sim_stub: a pure-Python (pymavlink) emulator of PX4 quadcopters that MAVSDK 4 accepts as PX4.

Instance i has system id offset+i+1 (component 1) and sends from 127.0.0.1:(vehicle base + i) to
127.0.0.1:(gcs base + i), PX4 SITL's multi-vehicle convention. Imports nothing from `groundstation`.

Test API::

    gcs, veh = free_port_blocks(4)
    with Swarm(count=4, gcs_base_port=gcs, vehicle_base_port=veh) as swarm:   # or SwarmProcess(...)
        swarm.truth()                      # [VehicleTruth], common NED frame around the first home
        swarm.inject(2, "link_down")       # faults: see FAULTS

    Swarm(..., response="px4")             # PX4's measured velocity response (+ estimate errors); "fast" = a
    Swarm(..., response={0: "px4", 3: "fast"})   # responsive lag; per system id, 0 = the others (README.md)
    Swarm(..., link="udp-shared", signing_key=key)   # every vehicle on one link (also tcp-server, tcp-client,
                                                     # pty: Swarm.link_path), MAVLink 2 signing (README.md)
"""

from sim_stub.api import Swarm, SwarmHandle, SwarmProcess, config_to_args
from sim_stub.geo import Geodetic
from sim_stub.kinematics import DEFAULT_RESPONSE, RESPONSES
from sim_stub.ports import free_port_blocks, free_udp_ports
from sim_stub.px4 import custom_mode, mode_name
from sim_stub.swarm import FAULTS, PX4_HOME, FaultSpec, PortInUseError, SwarmConfig, SwarmEngine
from sim_stub.truth import VehicleTruth

__all__ = [
    "DEFAULT_RESPONSE", "FAULTS", "PX4_HOME", "RESPONSES", "FaultSpec", "Geodetic", "PortInUseError", "Swarm",
    "SwarmConfig", "SwarmEngine", "SwarmHandle", "SwarmProcess", "VehicleTruth", "config_to_args", "custom_mode",
    "free_port_blocks", "free_udp_ports", "mode_name",
]
