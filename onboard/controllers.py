"""Build the mission's tracking controller the same way in the agent and in the in-process harness."""

from __future__ import annotations

from dataclasses import replace

from ffcommon.mission import Mission
from onboard.errors import ControllerInputError
from onboard.indi import IndiController
from onboard.smc import SmcController


def pose_latency(mission: Mission) -> float:
    """Pose latency the controllers predict across (s): ``sensors.pose_latency_s`` in whole control periods,
    as the simulator applies it."""
    h = mission.sim.control_period_s
    return round(mission.sensors.pose_latency_s / h) * h


def make_controller(mission: Mission, kind: str | None = None,
                    feedforward: bool | None = None) -> IndiController | SmcController:
    """The tracking controller of ``mission`` (``controller.kind`` unless ``kind`` is given).

    Parameters
    ----------
    mission
        Vehicle, gains, control rate, sensor latency.
    kind
        ``"indi"`` or ``"smc"``; default the mission's ``controller.kind``.
    feedforward
        Overrides ``controller.indi.feedforward`` (the ablation); INDI only.

    Raises
    ------
    ControllerInputError
        For an unknown kind, or ``feedforward`` with the SMC.
    """
    k = mission.controller.kind if kind is None else kind
    latency = pose_latency(mission)
    if k == "indi":
        gains = mission.controller.indi
        if feedforward is not None:
            gains = replace(gains, feedforward=bool(feedforward))
        return IndiController(mission.vehicle, gains, mission.sim.control_rate_hz, pose_latency_s=latency)
    if k == "smc":
        if feedforward is not None:
            raise ControllerInputError("feedforward", "the feed-forward switch is an INDI ablation")
        return SmcController(mission.vehicle, mission.controller.smc, mission.sim.control_rate_hz,
                             pose_latency_s=latency)
    raise ControllerInputError("kind", f"unknown controller {k!r} (expected 'indi' or 'smc')")
