"""groundstation: a ground-control station that flies a PX4 quadcopter swarm in affine formation.

Layers (dependencies point one way): ``tui -> station -> {loop, mission} -> link -> core``.
``core`` is pure numpy/scipy; ``link`` is the only package that imports mavsdk.
"""

__version__ = "0.1.0"
