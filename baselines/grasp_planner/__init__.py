"""The moving-object grasp planner of Marturi, Kopicki et al. (Algorithm 1), one concept a module:
:mod:`.task_space` (eqs. 8-9), :mod:`.ik` (anytime DE IK, eq. 7; Jacobian IK), :mod:`.hypotheses`
(grasp trajectories, eqs. 3-6), :mod:`.contact_model` (the learned grasp generator),
:mod:`.selection` (eqs. 10-11), :mod:`.planners` (local and PRM), :mod:`.policy` (the policy).
"""

from baselines.grasp_planner.contact_model import ContactModel, GraspGenerator, default_generator
from baselines.grasp_planner.hypotheses import GraspHypotheses
from baselines.grasp_planner.ik import DifferentialEvolutionIK, IKResult, IKSettings, JacobianIK
from baselines.grasp_planner.planners import LocalPlanner, PRMPlanner
from baselines.grasp_planner.policy import GraspPlannerPolicy
from baselines.grasp_planner.selection import HysteresisSelector, use_global_planner
from baselines.grasp_planner.task_space import task_space_error, trajectory_error

__all__ = [
    "GraspPlannerPolicy",
    "GraspHypotheses",
    "GraspGenerator",
    "ContactModel",
    "default_generator",
    "DifferentialEvolutionIK",
    "JacobianIK",
    "IKSettings",
    "IKResult",
    "LocalPlanner",
    "PRMPlanner",
    "HysteresisSelector",
    "use_global_planner",
    "task_space_error",
    "trajectory_error",
]
