"""The simulator: closed loops as pure functions, integrated by fixed-step RK4."""

from .integrate import Trajectory, rk4_step, simulate
from .loops import OpenLoop, PlatoonLoop, TrackingLoop

__all__ = ["OpenLoop", "PlatoonLoop", "TrackingLoop", "Trajectory", "rk4_step", "simulate"]
