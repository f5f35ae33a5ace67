"""Object-motion predictors (KDE + PSO, physics, MLP), the kinematic optimiser and their parts."""

from predictors.base import MotionPredictor
from predictors.kde import ConditionalKDE, KDEConfig, KDEPredictor
from predictors.kinematic import CorrectionResult, KinematicConfig, KinematicOptimizer
from predictors.physics import PhysicsPredictor, TuningResult
from predictors.pso import PSOConfig, PSOResult, maximize, minimize

__all__ = [
    "MotionPredictor",
    "ConditionalKDE",
    "KDEConfig",
    "KDEPredictor",
    "KinematicConfig",
    "KinematicOptimizer",
    "CorrectionResult",
    "PhysicsPredictor",
    "TuningResult",
    "PSOConfig",
    "PSOResult",
    "minimize",
    "maximize",
]
