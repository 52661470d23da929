"""The case study across several hosts (network namespaces), then under faults.

Each agent, simlink and the GCS run in their own namespace (``tests/e2e/netns.py``),
started through their real command lines under ``ip netns exec``; the GCS
side is ``tests/e2e/netns_gcs.py`` (``groundstation.mission_control``, as
``gcs run``). Cases: clean; (a) 50 ms delay + 10 % loss on every agent–agent
link; (b) the follower–follower link 4–5 cut; (c) every GCS link cut with
FS_GCS_ACTION = 1 (hold); (d) follower 5 killed; (e) the 4–5 link down for 8 vehicle
seconds, then up again. The figures of each case go
to ``<tmp>/<case>/figures.json`` and are printed. Ports 29000-29999, subnet
10.213.0.0/16 inside the namespaces only. Topology and outcomes:
``docs/multihost.md``.
"""

from __future__ import annotations

import json
import math
import os
import re
import select
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import Mission, load_mission
from groundstation.cli import plan_mission
from groundstation.metrics import compute_metrics
from groundstation.mission_control import FlightTimes
from groundstation.planfiles import write_plan
from groundstation.sitl import SitlLayout, agent_argv, ensure_keys, simlink_argv
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import Phase
from tests.e2e.netns import SIM_ADDRESS, Hosts, agent_address, namespaces, place_on_hosts, require_namespaces
from tests.onboard._agent_sitl import mission_copy

pytestmark = [pytest.mark.netns, pytest.mark.slow]

PORT_BASE = 29000
FAULT_AFTER_S = 6.0
"""Vehicle seconds into the mission phase at which a fault starts (mid-way through the 24 s leg)."""
IMPAIR_WINDOW_S = 0.5
"""Vehicle seconds of 50 ms delay + 10 % loss (125 control periods): every period then waits for the
neighbours' previous-step samples, ≥ 50 ms each, more after a loss (TCP retransmits), capped at
lost_timeout_s / 2 per wait; so ~10-60 wall seconds."""
KILLED = 5
"""Follower 5 hears 3 and 4; without it 2 and 4 still hear the leader through 2, 3 through the leader."""
CUT = (4, 5)
"""The only follower–follower edges are 2–4, 4–5, 5–3: cutting 4–5 leaves 1→2→4 and 1→3→5."""


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Mission, Path]:
    require_namespaces()
    tmp = tmp_path_factory.mktemp("netns")
    path = mission_copy(tmp, "case_study.toml", PORT_BASE)
    place_on_hosts(path)
    mission = load_mission(path)
    assert mission.team.host == SIM_ADDRESS and mission.team.member(3).host == agent_address(3)
    ensure_keys(mission)
    files = plan_mission(mission, "all", None, say=lambda s: None)
    write_plan(tmp / "plan", files)
    return path, mission, tmp / "plan"


@dataclass
class Flight:
    """What one run left behind."""

    layout: SitlLayout
    gcs: dict
    times: FlightTimes
    wall_s: float
    heal_vehicle_time_s: float = math.nan
    """Vehicle time at which the driver announced the heal (NaN without one)."""


def _expect(proc: subprocess.Popen, word: str, timeout_s: float, sup: ProcessSupervisor,
            allowed: tuple[str, ...]) -> str:
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith(word):
                return line.strip()
            assert not line.startswith("FAILED"), line + _tails(sup)
        sup.check(allowed)
    raise AssertionError(f"GCS driver: no {word} within {timeout_s:g} s (exit {proc.poll()})" + _tails(sup))


def _tails(sup: ProcessSupervisor) -> str:
    text = "".join(f"\n--- {c.name}\n{sup.tail(c, 6)}" for c in sup.children)
    gcs_log = sup.log_dir.parent / "gcs.log" if sup.log_dir is not None else None
    if gcs_log is not None and gcs_log.exists():
        text += "\n--- gcs\n" + "\n".join(gcs_log.read_text(encoding="utf-8").splitlines()[-8:])
    return text


def _fly(setup: tuple[Path, Mission, Path], name: str, fault: str = "none",
         on_fault=lambda hosts, sup: None, on_heal=lambda hosts, sup: None,
         allowed: tuple[str, ...] = (), window_s: float = IMPAIR_WINDOW_S) -> Flight:
    path, mission, plan = setup
    layout = SitlLayout(plan.parent / name)
    graph_links = [(a, b) for a, b in mission.graph.edges]
    wall0 = time.monotonic()
    heal_s = math.nan
    with namespaces(mission.team.ids, graph_links, prefix=f"ff{os.getpid() % 10000}{name[:4]}-") as hosts, \
            ProcessSupervisor(layout.process_logs_dir) as sup:
        for v in mission.team.ids:
            sup.start(f"agent-{v}", hosts.exec_argv(hosts.agent(v), agent_argv(path, layout, v, ("--startup-timeout", "300", "--sim-timeout", "120"))))
        out = layout.run_dir / "gcs.json"
        argv = [sys.executable, "-m", "tests.e2e.netns_gcs", "--mission", str(path), "--plan", str(plan),
                "--out", str(out), "--tlogs", str(layout.run_dir / "tlogs"), "--fault", fault,
                "--fault-after", f"{FAULT_AFTER_S:g}", "--window", f"{window_s:g}", "--kill", str(KILLED)]
        driver_log = (layout.run_dir / "gcs.log").open("w", encoding="utf-8")
        driver = subprocess.Popen(hosts.exec_argv(hosts.gcs, argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=driver_log, text=True, cwd=Path(__file__).resolve().parents[2])
        try:
            _expect(driver, "SCHEDULED", 420, sup, allowed)
            duration = 7.0 + 5.0 + 24.0 + 120.0
            sup.start("simlink", hosts.exec_argv(hosts.sim, simlink_argv(path, layout, realtime=False,
                                                                          duration_s=duration)))
            assert driver.stdin is not None
            driver.stdin.write("go\n")
            driver.stdin.flush()
            if fault != "none":
                _expect(driver, "FAULT", 300, sup, allowed)
                on_fault(hosts, sup)
                driver.stdin.write("ok\n")
                driver.stdin.flush()
                if fault in ("impair", "flap", "gcs"):
                    heal = _expect(driver, "HEAL", 300, sup, allowed).split()
                    heal_s = float(heal[1]) if len(heal) > 1 else math.nan  # "HEAL <vehicle time>" or "HEAL"
                    on_heal(hosts, sup)
                    driver.stdin.write("ok\n")
                    driver.stdin.flush()
            _expect(driver, "DONE", 300, sup, allowed)
            assert driver.wait(timeout=30) == 0
        finally:
            if driver.poll() is None:
                driver.kill()
                driver.wait()
            sup.stop_all(grace_s=10.0)
            driver_log.close()
    gcs = json.loads(out.read_text(encoding="utf-8"))
    times = FlightTimes(**{k: v for k, v in gcs["times"].items() if k != "uploads"})
    return Flight(layout, gcs, times, time.monotonic() - wall0, heal_s)


def _figures(mission: Mission, flight: Flight, alive: tuple[int, ...], until_s: float = math.inf) -> dict:
    """Ground-truth figures of a run over the vehicles in ``alive``; the formation error up to ``until_s``."""
    gt = np.load(flight.layout.groundtruth_dir / "groundtruth.npz")
    summary = json.loads((flight.layout.groundtruth_dir / "summary.json").read_text(encoding="utf-8"))
    t, pos = gt["time_s"], gt["position_ned"]
    col = {int(v): k for k, v in enumerate(gt["vehicle_ids"])}
    lead = mission.team.leader
    times = flight.times
    mission_window = (t >= times.mission_start_s + 2.0) & (t <= min(times.mission_end_s, until_s))
    errs = {}
    for v in alive:
        if v == lead:
            continue
        d = pos[mission_window, col[v]] - pos[mission_window, col[lead]] - mission.team.member(v).formation_offset_m
        errs[v] = float(np.max(np.linalg.norm(d, axis=1))) if len(d) else math.nan
    flying = (t >= times.formation_start_s) & (t <= times.mission_end_s)
    seps = [float(np.min(np.linalg.norm(pos[flying, col[i]] - pos[flying, col[j]], axis=1)))
            for i in mission.team.ids for j in mission.team.ids if i < j]
    out = {
        "wall_s": flight.wall_s,
        "sim_seconds": float(t[-1] - t[0]),
        "mission_formation_error_m": max(errs.values()) if errs else math.nan,
        **{f"mission_formation_error_{v}_m": e for v, e in errs.items()},
        "min_separation_m": min(seps),
        "min_vehicle_separation_m": summary.get("min_vehicle_separation_m"),
        "min_obstacle_clearance_m": summary.get("min_obstacle_clearance_m"),
        "collisions": int(summary.get("collision_count", 0)),
        "collisions_of_alive": sum(1 for c in summary.get("collisions", [])
                                   if c.get("a") in alive or c.get("b") in alive),
        "collision_records": summary.get("collisions", []),
        "lost_vehicles": summary.get("lost_vehicles", []),
        "neighbour_wait_timeouts": _neighbour_timeouts(flight.layout),
    }
    if mission.mission_phase is not None and math.isfinite(times.mission_end_s):
        k = int(np.clip(np.searchsorted(t, times.mission_end_s + mission.mission_phase.hover_time_s), 0, len(t) - 1))
        out["alive_in_target"] = bool(all(mission.mission_phase.target.contains(pos[k, col[v]]) for v in alive))
    return out


def _neighbour_timeouts(layout: SitlLayout) -> dict[str, int]:
    found = {}
    for log in sorted(layout.process_logs_dir.glob("agent-*.log")):
        m = re.findall(r"(\d+) neighbour wait time-outs", log.read_text(encoding="utf-8", errors="replace"))
        if m:
            found[log.stem] = int(m[-1])
    return found


def _phase_changes(layout: SitlLayout, vid: int) -> list[tuple[float, int]]:
    a = np.load(layout.agents_dir / f"agent_{vid}.npz")
    t, ph = a["time_s"], a["phase"]
    idx = np.nonzero(np.diff(ph))[0] + 1
    return [(float(t[k]), int(ph[k])) for k in idx]


def _record(flight: Flight, name: str, figures: dict) -> None:
    path = flight.layout.run_dir / "figures.json"
    path.write_text(json.dumps(figures, indent=2, sort_keys=True, default=str), encoding="utf-8")
    print(f"\nnetns {name}: {json.dumps(figures, sort_keys=True, default=str)}")


def test_case_study_across_hosts(setup) -> None:
    _, mission, _ = setup
    flight = _fly(setup, "clean")
    m = compute_metrics(mission, flight.layout, flight.times)
    figures = {**_figures(mission, flight, mission.team.ids), **{f"metrics.{k}": v for k, v in m.items()}}
    _record(flight, "clean", figures)
    assert m["formation_error_m"] <= 1e-3
    assert m["reconstruction_error_m"] < 1e-3 and m["reconstruction_time_s"] <= 2.0
    assert m["collisions"] == 0 and m["min_obstacle_clearance_m"] > 0.0
    assert m["all_in_target"] is True and m["lost_vehicles"] == []
    assert figures["mission_formation_error_m"] <= mission.planner.tracking_error_bound_m
    assert sum(figures["neighbour_wait_timeouts"].values()) == 0


def _no_failsafe(layout: SitlLayout, vehicles: tuple[int, ...]) -> dict[str, list[int]]:
    """Every vehicle's phase sequence; asserts mission → at target with no hold or landing in between."""
    seqs = {}
    for v in vehicles:
        phases = [p for _, p in _phase_changes(layout, v)]
        seqs[str(v)] = phases
        k = phases.index(Phase.MISSION)
        assert phases[k + 1] == Phase.HOVER_TARGET, (v, phases)
    return seqs


def _kept(mission: Mission, figures: dict, alive: tuple[int, ...]) -> None:
    """Formation kept and the team safe: the bound is the planner's tracking_error_bound_m, the margin the plan
    gave every vehicle around its reference (beyond it the planned separations are no longer guaranteed)."""
    assert figures["mission_formation_error_m"] <= mission.planner.tracking_error_bound_m, figures
    assert figures["collisions"] == 0 and figures["min_obstacle_clearance_m"] > 0.0, figures
    assert figures["alive_in_target"] is True, figures


def test_delay_and_loss_on_agent_links_keep_the_formation(setup) -> None:
    _, mission, _ = setup
    counts: dict[str, str] = {}

    def heal(hosts: Hosts, sup: ProcessSupervisor) -> None:
        counts["emulator"] = hosts.restore()

    flight = _fly(setup, "delay", "impair", on_fault=lambda h, s: h.impair(0.050, 0.10, seed=8), on_heal=heal)
    figures = _figures(mission, flight, mission.team.ids)
    figures.update(delay_s=0.050, loss=0.10, impaired_vehicle_s=flight.gcs["impaired_vehicle_s"],
                   impaired_wall_s=flight.gcs["impaired_wall_s"], emulator=counts.get("emulator", ""),
                   wall_s_per_control_period=flight.gcs["impaired_wall_s"] * mission.sim.control_period_s
                   / flight.gcs["impaired_vehicle_s"])
    figures["phases"] = _no_failsafe(flight.layout, mission.team.ids)
    _record(flight, "delay", figures)
    _kept(mission, figures, mission.team.ids)
    assert figures["lost_vehicles"] == []
    forwarded, dropped = (int(x) for x in re.findall(r"\d+", counts["emulator"])[:2])
    assert forwarded > 0 and 0.03 < dropped / (forwarded + dropped) < 0.2, counts  # the loss took place
    # the lockstep consensus waits for each neighbour's previous-step sample: a link round per period at least
    assert figures["wall_s_per_control_period"] >= 0.8 * 0.050


def test_follower_link_cut_keeps_the_formation(setup) -> None:
    _, mission, _ = setup
    assert CUT in mission.graph.edges or CUT[::-1] in mission.graph.edges
    flight = _fly(setup, "cut", "cut", on_fault=lambda h, s: h.cut(*CUT))
    figures = _figures(mission, flight, mission.team.ids)
    figures["cut"] = list(CUT)
    figures["phases"] = _no_failsafe(flight.layout, mission.team.ids)
    _record(flight, "cut", figures)
    _kept(mission, figures, mission.team.ids)
    assert figures["lost_vehicles"] == []
    waits = figures["neighbour_wait_timeouts"]
    assert waits.get(f"agent-{CUT[0]}", 0) >= 1 and waits.get(f"agent-{CUT[1]}", 0) >= 1, waits  # they noticed


FLAP_WINDOW_S = 8.0
"""Vehicle seconds the 4–5 link stays down in the flap case: past the observer's neighbour time-out and
the transport's 2 s wall-clock lease (it took 6.9–8.1 wall seconds here), so zenoh has to dial again."""


def _last_heard(layout: SitlLayout, vid: int) -> dict[int, float]:
    """Vehicle time of the last sample agent ``vid`` heard from each neighbour (from its exit line)."""
    text = (layout.process_logs_dir / f"agent-{vid}.log").read_text(encoding="utf-8", errors="replace")
    found = re.findall(r"last sample heard from (.*)", text)
    assert found, f"agent {vid} printed no 'last sample heard' line"
    return {int(j): float(t) for j, t in re.findall(r"(\d+) at t = ([0-9.]+) s", found[-1])}


def test_follower_link_flap_recovers(setup) -> None:
    _, mission, _ = setup
    flight = _fly(setup, "flap", "flap", on_fault=lambda h, s: h.cut(*CUT), on_heal=lambda h, s: h.heal(*CUT),
                  window_s=FLAP_WINDOW_S)
    figures = _figures(mission, flight, mission.team.ids)
    heard = {v: _last_heard(flight.layout, v) for v in CUT}
    figures.update(flap=list(CUT), down_vehicle_s=FLAP_WINDOW_S, heal_vehicle_time_s=flight.heal_vehicle_time_s,
                   last_heard={str(v): h for v, h in heard.items()})
    figures["phases"] = _no_failsafe(flight.layout, mission.team.ids)
    _record(flight, "flap", figures)
    _kept(mission, figures, mission.team.ids)
    assert figures["lost_vehicles"] == []
    a, b = CUT
    # after the heal they hear each other again, until the end of the flight
    assert heard[a][b] > flight.heal_vehicle_time_s + 1.0 and heard[b][a] > flight.heal_vehicle_time_s + 1.0, heard
    assert heard[a][b] >= flight.times.mission_end_s and heard[b][a] >= flight.times.mission_end_s, heard


def test_gcs_link_cut_triggers_the_configured_failsafe(setup) -> None:
    _, mission, _ = setup
    flight = _fly(setup, "gcs", "gcs", on_fault=lambda h, s: h.cut_gcs(), on_heal=lambda h, s: h.heal_gcs())
    gcs = flight.gcs
    figures = _figures(mission, flight, mission.team.ids, until_s=gcs["fault_vehicle_time_s"])
    hold_at = {}
    for v in mission.team.ids:
        changes = _phase_changes(flight.layout, v)
        phases = [p for _, p in changes]
        k = phases.index(Phase.MISSION)
        assert phases[k + 1] == Phase.HOVER, (v, phases)  # FS_GCS_ACTION = 1: hold
        hold_at[str(v)] = changes[k + 1][0] - gcs["fault_vehicle_time_s"]
    figures.update(fs_gcs_timeout_s=gcs["fs_gcs_timeout_s"], fs_gcs_action_before=gcs["fs_gcs_action_before"],
                   hold_after_cut_vehicle_s=hold_at, phases_after_gcs_loss=gcs["phases_after_gcs_loss"])
    _record(flight, "gcs", figures)
    assert gcs["fs_gcs_action_before"] == [0.0] * len(mission.team.ids)
    assert gcs["all_hold"] is True and gcs["landed"] is True
    assert all(0.0 < dt for dt in hold_at.values()), hold_at
    assert max(hold_at.values()) - min(hold_at.values()) < 1.0, hold_at  # the whole team held together
    assert figures["collisions"] == 0 and figures["min_separation_m"] > 1.0


def test_killed_follower_leaves_the_others_safe(setup) -> None:
    _, mission, _ = setup
    alive = tuple(v for v in mission.team.ids if v != KILLED)

    def kill(hosts: Hosts, sup: ProcessSupervisor) -> None:
        next(c for c in sup.children if c.name == f"agent-{KILLED}").process.kill()

    flight = _fly(setup, "kill", "kill", on_fault=kill, allowed=(f"agent-{KILLED}",))
    figures = _figures(mission, flight, alive)
    figures["killed"] = KILLED
    figures["phases"] = _no_failsafe(flight.layout, alive)
    _record(flight, "kill", figures)
    # simlink holds a lost vehicle at its last motor command: the dead vehicle may crash, nobody else may
    assert figures["collisions_of_alive"] == 0, figures["collision_records"]
    assert all(c["a"] == KILLED and c["b"] in ("ground", *(o.name for o in mission.obstacles))
               for c in figures["collision_records"]), figures["collision_records"]
    assert figures["mission_formation_error_m"] <= mission.planner.tracking_error_bound_m, figures
    assert figures["min_obstacle_clearance_m"] > 0.0 or figures["collision_records"], figures
    assert figures["alive_in_target"] is True, figures
    assert figures["lost_vehicles"] in ([KILLED], [str(KILLED)], str(KILLED)), figures["lost_vehicles"]
