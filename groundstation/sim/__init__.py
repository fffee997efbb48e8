"""Offline simulation of missions with the pure control core (no MAVSDK, no emulator)."""

from groundstation.sim.offline import SimulationMetrics, SimulationResult, simulate, write_csv

__all__ = ["SimulationMetrics", "SimulationResult", "simulate", "write_csv"]
