"""MIQP minimum-snap trajectory planner of the ground station (paper §IV), fast and certified.

Public API::

    from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner
    plan = FormationPhasePlanner(mission).plan(mode="fast")
    plan.trajectories[vehicle_id]   # PiecewisePolynomial, 4 axes, Bernstein, phase time
    plan.certificate.passed         # always True for a returned plan
"""

from groundstation.planner.api import PHASES, plan_phase
from groundstation.planner.certificate import Certificate, Violation, certify
from groundstation.planner.formation import FormationPhasePlanner, formation_problem
from groundstation.planner.mission import MissionPhasePlanner, formation_box, mission_problem
from groundstation.planner.plan import Plan

__all__ = ["PHASES", "plan_phase", "Certificate", "FormationPhasePlanner", "MissionPhasePlanner", "Plan", "Violation", "certify",
           "formation_box", "formation_problem", "mission_problem"]
