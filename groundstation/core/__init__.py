"""Pure control core: numpy/scipy (and pymap3d) only; no asyncio, I/O, clock or logging.

Implements Zhang et al., Mathematics 2024, 12, 954: affine formations with stress matrices, APF obstacle
avoidance with a rotational force, and the control step. See each module's docstring for the decisions taken
where the paper is inconsistent.
"""

from groundstation.core.apf import (
    ROTATION_RULES,
    Obstacles,
    repulsion,
    repulsion_potential,
    rotational_force,
    separation_force,
    separation_potential,
)
from groundstation.core.control import (
    ControlParams,
    clamp_norm,
    clamp_speed,
    control_accel,
    integrate,
    velocity_command,
)
from groundstation.core.control_step import ControlStep
from groundstation.core.formation import (
    PAPER_EDGES_6,
    SHAPES,
    Formation,
    check_leaders,
    make_formation,
    rotation_ne,
    slot_positions_ne,
    slot_velocities_ne,
)
from groundstation.core.frames import GeodeticOrigin, geodetic_to_ned, ned_to_geodetic
from groundstation.core.limits import (
    Geofence,
    breach_within,
    inside_geofence,
    min_separation,
    pairwise_distances,
)
from groundstation.core.stress import stress_matrix

__all__ = [
    "PAPER_EDGES_6",
    "ROTATION_RULES",
    "SHAPES",
    "ControlParams",
    "ControlStep",
    "Formation",
    "GeodeticOrigin",
    "Geofence",
    "Obstacles",
    "breach_within",
    "check_leaders",
    "clamp_norm",
    "clamp_speed",
    "control_accel",
    "geodetic_to_ned",
    "inside_geofence",
    "integrate",
    "make_formation",
    "min_separation",
    "ned_to_geodetic",
    "pairwise_distances",
    "repulsion",
    "repulsion_potential",
    "rotation_ne",
    "rotational_force",
    "separation_force",
    "separation_potential",
    "slot_positions_ne",
    "slot_velocities_ne",
    "stress_matrix",
    "velocity_command",
]
