"""One call for either phase (what the GCS CLI needs)."""

from __future__ import annotations

from ffcommon.mission import Mission
from groundstation.planner.formation import FormationPhasePlanner
from groundstation.planner.mission import MissionPhasePlanner
from groundstation.planner.plan import Plan

PHASES = ("formation", "mission")
"""Phases the planner plans."""


def plan_phase(mission: Mission, phase: str, mode: str | None = None, solver: str | None = None,
               time_limit_s: float | None = None) -> Plan:
    """Plan ``phase`` (``"formation"`` or ``"mission"``) of ``mission``; defaults from its ``[planner]`` table.

    Raises
    ------
    ValueError
        For an unknown phase or a mission without that phase.
    PlannerError
        Typed reason when no certified plan is returned.
    """
    if phase == "formation":
        return FormationPhasePlanner(mission).plan(mode, solver, time_limit_s)
    if phase == "mission":
        return MissionPhasePlanner(mission).plan(mode, solver, time_limit_s)
    raise ValueError(f"unknown phase {phase!r}: use one of {PHASES}")
