"""A deterministic, Numba-accelerated LiDAR + IMU simulator: lo-bench's built-in data."""

from lo_core.simulator.source import SimulatedSequence, SimulationSpec

__all__ = ["SimulatedSequence", "SimulationSpec"]
