"""Object-motion predictors (KDE + PSO, physics, MLP), the kinematic optimiser and their parts."""

from predictors.base import MotionPredictor
from predictors.pso import PSOConfig, PSOResult, maximize, minimize

__all__ = ["MotionPredictor", "PSOConfig", "PSOResult", "minimize", "maximize"]
