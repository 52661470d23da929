"""The flight sequence of a mission, as the GCS runs it over MAVLink.

connect → upload (FTP, CRC-verified) → arm → take off → start the formation
and mission phases at common vehicle times → watch until every vehicle
hovers at the target → land. Used by ``gcs dispatch`` (agents started by
hand) and ``gcs run`` (SITL started by the GCS).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from ffcommon import gcslink
from ffcommon.mission import Mission
from groundstation.errors import GroundStationError, LinkError
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.planfiles import PlanFiles

# Phase numbers as the agents report them in HEARTBEAT custom_mode (onboard.phases.Phase).
PHASE_NAMES = {0: "idle", 1: "armed", 2: "take-off", 3: "hover", 4: "formation", 5: "mission", 6: "at target",
               7: "landing"}
IDLE, ARMED, TAKEOFF, HOVER, FORMATION, MISSION, HOVER_TARGET, LANDING = range(8)
SILENT_AFTER_S = 3.5
"""A vehicle whose last HEARTBEAT is older than this (s, three missed 1 Hz beats) counts as silent."""
BOOT_TIMEOUT_S = 300.0
"""Longest wall time a vehicle reporting MAV_STATE_BOOT may take to get ready (s): on a cold kernel cache five
agents compiling at once on two cores take minutes."""


class MissionFailed(GroundStationError, RuntimeError):
    """The mission could not be carried out (a vehicle refused, went silent, or a step timed out)."""

    def __init__(self, step: str, detail: str) -> None:
        self.step = step
        self.detail = detail
        super().__init__(f"{step}: {detail}")


@dataclass
class FlightTimes:
    """Vehicle times of the sequence (s)."""

    formation_start_s: float = math.nan
    """Start of the formation phase."""
    mission_start_s: float = math.nan
    """Start of the mission phase (= end of the formation phase)."""
    mission_end_s: float = math.nan
    """End of the leader's mission trajectory."""
    at_target_s: float = math.nan
    """When every vehicle reported "at target"."""
    landed_s: float = math.nan
    """When every vehicle was back on the ground, disarmed."""
    uploads: dict[str, dict[int, dict]] = field(default_factory=dict)
    """Upload reports per phase and vehicle (attempts, retransmissions, CRC)."""


class MissionControl:
    """Commands a team over MAVLink.

    Parameters
    ----------
    mission
        The mission.
    links
        One link per vehicle id.
    say
        Where progress lines go.
    check
        Called while waiting (e.g. to notice a dead SITL process); may raise.
    """

    def __init__(self, mission: Mission, links: dict[int, VehicleLink], say: Callable[[str], None],
                 check: Callable[[], None] = lambda: None) -> None:
        self.mission = mission
        self.links = links
        self.say = say
        self.check = check
        self.times = FlightTimes()
        self._rate: float | None = None

    @classmethod
    def connect(cls, mission: Mission, tlog_dir: Path | None, say: Callable[[str], None], *,
                check: Callable[[], None] = lambda: None, timeout_s: float = 60.0,
                boot_timeout_s: float | None = None, host: str | None = None, require_sensors: bool = True,
                progress: Callable[[str], None] | None = None) -> "MissionControl":
        """Open a signed link to every vehicle and wait until each is ready (and has sensor-backed telemetry).

        A vehicle is ready when its heartbeat reports a state past MAV_STATE_BOOT.

        Parameters
        ----------
        timeout_s
            Wall seconds a vehicle may stay silent (no heartbeat for :data:`SILENT_AFTER_S`).
        boot_timeout_s
            Wall seconds a vehicle that reports MAV_STATE_BOOT may take to get ready (None:
            :data:`BOOT_TIMEOUT_S`).
        progress
            Called about twice a second with a one-line state of the wait (e.g. a status line).

        Raises
        ------
        MissionFailed
            A vehicle was silent or still booting at its limit; the message says what each one last reported.
        """
        links: dict[int, VehicleLink] = {}
        try:
            for vid in mission.team.ids:
                m = mission.team.member(vid)
                tlog = Path(tlog_dir) / f"vehicle_{vid}.tlog" if tlog_dir is not None else None
                if tlog is not None:
                    tlog.parent.mkdir(parents=True, exist_ok=True)
                links[vid] = VehicleLink(vid, host or m.host, m.gcs_port,
                                         key=gcs_signing_key(mission, vid), tlog=tlog)
            mc = cls(mission, links, say, check)
            mc._await_ready(timeout_s, BOOT_TIMEOUT_S if boot_timeout_s is None else boot_timeout_s, progress)
            if require_sensors:
                mc._wait(lambda: all(l.telemetry.time_boot_s > 0.2 for l in links.values()), timeout_s, "connect",
                         lambda: "no telemetry with sensor data from " + mc._lagging(lambda l: l.telemetry.time_boot_s > 0.2))
        except BaseException:
            for link in links.values():
                link.close()
            raise
        say(f"connected to {len(links)} vehicle(s): " + ", ".join(str(v) for v in links))
        for link in links.values():
            if link.clock_warning():
                say(f"warning: {link.clock_warning()}")
        return mc

    def _await_ready(self, timeout_s: float, boot_timeout_s: float, progress: Callable[[str], None] | None) -> None:
        """Wait until every vehicle's heartbeat reports it ready (see :meth:`connect`)."""
        def heard(link: VehicleLink) -> bool:  # a vehicle that fell silent while booting is silent again
            return time.monotonic() - link.telemetry.heartbeat_at_s < SILENT_AFTER_S

        def ready(link: VehicleLink) -> bool:
            return heard(link) and link.telemetry.system_status != mavlink.MAV_STATE_BOOT

        start = time.monotonic()
        next_progress = start
        links = self.links
        while not all(ready(l) for l in links.values()):
            waited = time.monotonic() - start
            silent = [l for l in links.values() if not heard(l)]
            limit = timeout_s if silent else max(timeout_s, boot_timeout_s)
            if waited > limit:
                detail = "; ".join(f"vehicle {v}: {l.last_report()}" for v, l in links.items() if not ready(l))
                raise MissionFailed("connect", f"not every vehicle ready after {limit:g} s: {detail}")
            if progress is not None and time.monotonic() >= next_progress:
                next_progress = time.monotonic() + 0.5
                n_ready = sum(ready(l) for l in links.values())
                if len(silent) == len(links):
                    text = f"waiting for the vehicles' heartbeats: none heard yet, {waited:.0f} s"
                else:
                    text = f"preparing flight code: {n_ready}/{len(links)} ready, {waited:.0f} s"
                    text += f", {len(silent)} silent" if silent else ""
                progress(text)
            self.pump()
            self.check()

    def close(self) -> None:
        """Close every link (flushes the tlogs)."""
        for link in self.links.values():
            link.close()

    # -- helpers ---------------------------------------------------------------------------
    def pump(self, timeout_s: float = 0.02) -> None:
        """Read telemetry from every link."""
        for link in self.links.values():
            link.pump(timeout_s / max(len(self.links), 1))

    def _lagging(self, ok: Callable[[VehicleLink], bool]) -> str:
        bad = [str(v) for v, l in self.links.items() if not ok(l)]
        return "vehicle(s) " + ", ".join(bad) if bad else "none"

    def _wait(self, cond: Callable[[], bool], timeout_s: float, step: str, why: Callable[[], str]) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise MissionFailed(step, f"timed out after {timeout_s:g} s: {why()}")
            self.pump()
            self.check()

    def vehicle_time_s(self) -> float:
        """Newest vehicle time seen in telemetry (s)."""
        return max(l.telemetry.time_boot_s for l in self.links.values())

    def _sim_rate(self) -> float:
        """Vehicle seconds per wall second, measured over half a second."""
        t0, w0 = self.vehicle_time_s(), time.monotonic()
        while time.monotonic() - w0 < 0.5:
            self.pump()
        rate = (self.vehicle_time_s() - t0) / (time.monotonic() - w0)
        return max(rate, 0.05)

    def phases(self) -> dict[int, int]:
        """Reported phase of every vehicle."""
        return {v: l.telemetry.phase for v, l in self.links.items()}

    def _all_in(self, wanted: tuple[int, ...]) -> bool:
        return all(p in wanted for p in self.phases().values())

    def _describe(self) -> str:
        return ", ".join(f"{v}: {PHASE_NAMES.get(p, p)}" for v, p in self.phases().items())

    # -- sequence --------------------------------------------------------------------------
    def upload(self, plan: PlanFiles, progress: Callable[[int], None] = lambda n: None) -> None:
        """Upload every vehicle's files by MAVLink FTP (CRC-verified)."""
        for phase, table in (("formation", plan.formation), ("mission", plan.mission)):
            self.times.uploads[phase] = {}
            for vid, data in table.items():
                try:
                    report = self.links[vid].upload_trajectory(data, phase)
                except LinkError as exc:
                    raise MissionFailed("upload", str(exc)) from None
                self.times.uploads[phase][vid] = {"bytes": len(data), "crc32": f"{gcslink.plan_crc(data):08x}",
                                                  "attempts": report.attempts,
                                                  "retransmissions": report.retransmissions}
                progress(1)

    def take_off(self, altitude_m: float, timeout_s: float = 120.0) -> None:
        """Arm every vehicle and climb to ``altitude_m``; returns when all hover."""
        for vid, link in self.links.items():
            try:
                link.arm()
            except LinkError as exc:
                raise MissionFailed("arm", str(exc)) from None
        for vid, link in self.links.items():
            try:
                link.takeoff(altitude_m)
            except LinkError as exc:
                raise MissionFailed("take-off", str(exc)) from None
        self._wait(lambda: self._all_in((HOVER,)), timeout_s, "take-off", self._describe)
        self.say(f"all vehicles hover at {altitude_m:g} m")

    def start_phases(self, plan: PlanFiles, *, margin_wall_s: float = 1.5, settle_s: float = 1.0) -> None:
        """Schedule the formation phase for all and the mission phase right after it, at common vehicle times."""
        rate = self._sim_rate()
        now = self.vehicle_time_s()
        t_f = math.ceil((now + max(settle_s, rate * margin_wall_s)) * 10.0) / 10.0
        t_m = t_f + plan.formation_duration_s()
        duration = plan.mission_duration_s()
        leader = self.mission.team.leader
        try:
            for vid, link in self.links.items():
                link.start_trajectory("formation", t_f, gcslink.plan_crc(plan.formation[vid]))
            for vid, link in self.links.items():
                if vid == leader:
                    link.start_trajectory("mission", t_m, gcslink.plan_crc(plan.mission[vid]))
                else:
                    link.follow_observer(t_m, duration)
        except LinkError as exc:
            for link in self.links.values():
                try:
                    link.hold()
                except LinkError:
                    pass
            raise MissionFailed("start", f"{exc}; every vehicle was told to hold") from None
        self.times.formation_start_s, self.times.mission_start_s = t_f, t_m
        self.times.mission_end_s = t_m + duration
        self.say(f"formation phase at t = {t_f:.2f} s, mission phase at t = {t_m:.2f} s "
                 f"(vehicle time; simulator at {rate:.1f}x real time)")

    def schedule(self, plan: PlanFiles, takeoff_time_s: float) -> None:
        """Schedule the whole timeline in vehicle time: take-off, formation phase, mission phase.

        Sent before the simulator runs, this makes a lockstep run reproducible:
        nothing depends on when a command crossed the wire.
        """
        m = self.mission
        t_f = takeoff_time_s + m.takeoff.climb_time_s + m.takeoff.settle_time_s
        t_m = t_f + plan.formation_duration_s()
        duration = plan.mission_duration_s()
        try:
            for vid, link in self.links.items():
                link.schedule_takeoff(takeoff_time_s, m.takeoff.altitude_m)
            for vid, link in self.links.items():
                link.start_trajectory("formation", t_f, gcslink.plan_crc(plan.formation[vid]))
                if vid == m.team.leader:
                    link.start_trajectory("mission", t_m, gcslink.plan_crc(plan.mission[vid]))
                else:
                    link.follow_observer(t_m, duration)
        except LinkError as exc:
            raise MissionFailed("schedule", str(exc)) from None
        self.times.formation_start_s, self.times.mission_start_s = t_f, t_m
        self.times.mission_end_s = t_m + duration
        self.say(f"scheduled: take-off at t = {takeoff_time_s:g} s, formation phase at {t_f:g} s, "
                 f"mission phase at {t_m:g} s, mission end at {t_m + duration:g} s (vehicle time)")

    def watch(self, timeout_s: float, on_tick: Callable[[], None] = lambda: None) -> None:
        """Wait until every vehicle hovers at the target."""
        def done() -> bool:
            on_tick()
            return self._all_in((HOVER_TARGET,))
        self._wait(done, timeout_s, "mission", self._describe)
        self.times.at_target_s = self.vehicle_time_s()
        self.say("every vehicle hovers at the target")

    def hover(self, seconds: float, timeout_s: float = 120.0) -> None:
        """Let ``seconds`` of vehicle time pass."""
        t0 = self.vehicle_time_s()
        self._wait(lambda: self.vehicle_time_s() >= t0 + seconds, timeout_s, "hover", lambda: "vehicle time stalled")

    def land(self, timeout_s: float = 120.0) -> None:
        """Land every vehicle and wait until all are disarmed on the ground."""
        for vid, link in self.links.items():
            try:
                link.land()
            except LinkError as exc:
                raise MissionFailed("land", str(exc)) from None
        self._wait(lambda: self._all_in((IDLE,)), timeout_s, "land", self._describe)
        self.times.landed_s = self.vehicle_time_s()
        self.say("all vehicles landed and disarmed")
