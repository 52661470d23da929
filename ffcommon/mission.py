"""The mission schema: frozen dataclasses and the validating TOML loader.

Every part of formflight reads the same mission file. :func:`load_mission`
checks it completely on load and raises :class:`ffcommon.errors.MissionError`
naming the file, the field and the problem. Units are SI; positions are
NED (z down) unless a field says otherwise. The layout is documented in
``docs/mission-files.md``.
"""

from __future__ import annotations

import ipaddress
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ffcommon.control_config import ControllerConfig, parse_controller
from ffcommon.errors import MissionError
from ffcommon.minkowski import Box, GrownPolytope, Intrusion, configuration_obstacle, point_intrusion
from ffcommon.observer_config import ObserverConfig, parse_observer
from ffcommon.tomlreader import TableReader, shown
from ffcommon.trajfile import MAX_SEGMENT_DURATION_S
from ffcommon.wording import box_extent, direction, num, vec

# Ranges of the time fields. Without them a phase of 1e9 s planned and then failed writing its trajectory file, and
# a waypoint at 1e12 s made the planner allocate by the phase's length.
MIN_PHASE_DURATION_S: float = 0.1
"""Shortest formation phase (s): no team re-forms faster; shorter ones only overflow the snap cost (∝ T⁻⁷)."""
MAX_PHASE_DURATION_S: float = MAX_SEGMENT_DURATION_S
"""Longest formation phase, and latest mission waypoint (s): one hour, beyond any battery, and the longest segment
a trajectory file carries (:data:`ffcommon.trajfile.MAX_SEGMENT_DURATION_S`)."""
MAX_HOLD_TIME_S: float = 3600.0
"""Longest hover at the target and longest settle after take-off (s)."""
MAX_SIM_DURATION_S: float = 86400.0
"""Longest default simulated run (s): a day of simulated time."""
MIN_CONTROL_RATE_HZ: float = 10.0
"""Slowest control loop (Hz); no quadrotor flies on less."""
MAX_SOLVE_TIME_S: float = 3600.0
"""Longest planner time limit (s)."""
TAKEOFF_ALTITUDE_RANGE_M: tuple[float, float] = (0.5, 50.0)
"""Take-off altitude (m): the agent's ``MIS_TAKEOFF_ALT`` parameter takes the same range."""
CLIMB_TIME_RANGE_S: tuple[float, float] = (0.5, 60.0)
"""Take-off climb time (s): the agent's ``FF_CLIMB_TIME`` parameter takes the same range."""
MAX_NAME_BYTES: int = 32
"""Longest mission name in UTF-8 bytes: the mission-name field of a trajectory file's header."""
MAX_OBSTACLE_NAME_CHARS: int = 64
"""Longest obstacle name (printable characters): it appears in the planner's one-line errors."""


# --------------------------------------------------------------------------
# Vehicle
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one quadrotor (quad-X, PX4 rotor numbering).

    Rotor geometry and spin directions are those of :func:`rotor_layout`.
    """

    mass_kg: float
    """Total mass (kg)."""
    arm_length_m: float
    """Centre-to-rotor distance (m)."""
    inertia_kg_m2: np.ndarray
    """Principal moments of inertia J = diag(Jx, Jy, Jz) in FRD (kg·m²)."""
    rotor_inertia_kg_m2: float
    """Inertia of one rotor + propeller about its axis (kg·m²); the G2 yaw term."""
    thrust_coefficient: float
    """k_f: thrust of one rotor T_i = k_f ω_i² (N/(rad/s)²)."""
    torque_coefficient: float
    """k_m: reaction torque of one rotor |μ_i| = k_m ω_i² (N·m/(rad/s)²)."""
    motor_time_constant_s: float
    """τ_m of the first-order motor ω̇ = (ω_c − ω)/τ_m (s)."""
    rotor_speed_min_rad_s: float
    """Lowest commanded rotor speed while armed (rad/s)."""
    rotor_speed_max_rad_s: float
    """Highest rotor speed (rad/s)."""
    rotor_drag_coefficient: float
    """Linear rotor-drag coefficient d (kg/s): f = −d (v_body with z removed); 0 turns it off."""
    body_half_extent_m: np.ndarray
    """Half extents (m) of the world-aligned box that contains the vehicle at any attitude."""
    max_tilt_rad: float
    """Largest tilt the planner and geofence accept (rad)."""
    max_body_rate_rad_s: float
    """Largest body rate the planner's certificate accepts (rad/s)."""

    @property
    def body_box(self) -> Box:
        """The world-aligned box ``±body_half_extent_m`` around the vehicle's centre (what obstacles are kept from)."""
        return Box.centred(self.body_half_extent_m)

    @property
    def max_total_thrust_n(self) -> float:
        """Thrust of all four rotors at full speed (N)."""
        return 4.0 * self.thrust_coefficient * self.rotor_speed_max_rad_s ** 2

    @property
    def thrust_to_weight(self) -> float:
        """Max total thrust over weight."""
        return self.max_total_thrust_n / (self.mass_kg * 9.80665)

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed that balances gravity with all four rotors (rad/s)."""
        return float(np.sqrt(self.mass_kg * 9.80665 / (4.0 * self.thrust_coefficient)))


def rotor_layout(arm_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotor positions (FRD, m) and spin directions of the quad-X frame.

    PX4 quad_x numbering: 1 front-right, 2 rear-left (counter-clockwise
    seen from above, ``spin = +1``), 3 front-left, 4 rear-right (clockwise,
    ``spin = -1``). A rotor's drag torque on the body opposes its spin, so a
    counter-clockwise rotor yaws the body clockwise seen from above, which is
    positive about FRD +z: ``μ_z = Σ spin_i (k_m ω_i² + I_r ω̇_i)``.

    Returns
    -------
    positions, spin
        ``(4, 3)`` rotor positions and ``(4,)`` spin signs.
    """
    a = arm_length_m / np.sqrt(2.0)
    positions = np.array([[a, a, 0.0], [-a, -a, 0.0], [a, -a, 0.0], [-a, a, 0.0]])
    spin = np.array([1.0, 1.0, -1.0, -1.0])
    return positions, spin


def allocation_matrix(vehicle: VehicleParams) -> np.ndarray:
    """G1: ``[μx, μy, μz, T] = G1 @ ω²`` (N·m, N); T is the thrust magnitude (along −z_FRD)."""
    pos, spin = rotor_layout(vehicle.arm_length_m)
    kf, km = vehicle.thrust_coefficient, vehicle.torque_coefficient
    g1 = np.zeros((4, 4))
    for i in range(4):
        # thrust f = (0, 0, -T) at r = (x, y, 0): μ = r × f = (-y T, x T, 0)
        x, y = pos[i, 0], pos[i, 1]
        g1[0, i] = -y * kf
        g1[1, i] = x * kf
        g1[2, i] = spin[i] * km
        g1[3, i] = kf
    return g1


def yaw_inertia_matrix(vehicle: VehicleParams) -> np.ndarray:
    """G2: ``[μx, μy, μz, T] += G2 @ ω̇`` — rotor spin-up reaction on the yaw axis (N·m per rad/s²)."""
    _, spin = rotor_layout(vehicle.arm_length_m)
    g2 = np.zeros((4, 4))
    g2[2, :] = spin * vehicle.rotor_inertia_kg_m2
    return g2


# --------------------------------------------------------------------------
# Team, graph, obstacles, phases
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class TeamMember:
    """One vehicle of the team and its endpoints."""

    id: int
    """MAVLink system id (1..250); the leader is the team's ``leader``."""
    initial_position_m: np.ndarray
    """Where it stands before take-off, NED (m); z = 0 is the ground."""
    initial_yaw_rad: float
    """Heading before take-off (rad, NED: 0 = north, positive clockwise from above)."""
    formation_offset_m: np.ndarray
    """δp_i: offset from the leader's reference in formation, NED (m); zero for the leader."""
    formation_offset_yaw_rad: float
    """δψ_i: yaw offset from the leader's reference (rad)."""
    hil_port: int
    """UDP port of simlink's HIL endpoint for this vehicle (simlink listens)."""
    gcs_port: int
    """UDP port of the agent's MAVLink server toward the GCS (agent listens)."""
    zenoh_port: int
    """TCP port of the agent's zenoh listener."""
    host: str = "127.0.0.1"
    """IP address of this vehicle's computer: its zenoh listener, its MAVLink server toward the GCS and
    the source of its HIL traffic (default: ``team.host``)."""


@dataclass(frozen=True)
class Team:
    """The vehicles and who leads."""

    leader: int
    """System id of the leader."""
    members: tuple[TeamMember, ...]
    """All vehicles, leader included, in file order."""
    host: str
    """Host (IP) on which simlink, agents and GCS meet by default: simlink's HIL endpoint, and every
    vehicle's address unless its ``[[team.vehicle]]`` gives its own ``host``."""

    @property
    def hosts(self) -> tuple[str, ...]:
        """Every distinct address of the team: ``host`` first, then the vehicles' own, in file order."""
        return tuple(dict.fromkeys((self.host, *(m.host for m in self.members))))

    @property
    def ids(self) -> tuple[int, ...]:
        """System ids in file order."""
        return tuple(m.id for m in self.members)

    @property
    def followers(self) -> tuple[int, ...]:
        """Ids of every vehicle but the leader."""
        return tuple(m.id for m in self.members if m.id != self.leader)

    def member(self, vehicle_id: int) -> TeamMember:
        """The member with system id ``vehicle_id``."""
        for m in self.members:
            if m.id == vehicle_id:
                return m
        raise KeyError(vehicle_id)


@dataclass(frozen=True)
class CommunicationGraph:
    """The paper's communication graph.

    Edges that touch the leader are directed leader → follower (the leader
    hears no one); edges between followers are undirected.
    """

    leader: int
    """System id of the leader."""
    edges: tuple[tuple[int, int], ...]
    """Edges as written in the mission, normalised so that a leader edge is (leader, follower)."""

    def neighbours_heard_by(self, vehicle_id: int) -> tuple[int, ...]:
        """Ids whose messages ``vehicle_id`` listens to (sorted)."""
        if vehicle_id == self.leader:
            return ()
        out: set[int] = set()
        for a, b in self.edges:
            if a == self.leader and b == vehicle_id:
                out.add(a)
            elif a != self.leader and b != self.leader:
                if a == vehicle_id:
                    out.add(b)
                elif b == vehicle_id:
                    out.add(a)
        return tuple(sorted(out))

    def listeners_of(self, vehicle_id: int) -> tuple[int, ...]:
        """Ids that listen to ``vehicle_id`` (sorted)."""
        ids = {v for e in self.edges for v in e}
        return tuple(sorted(j for j in ids if vehicle_id in self.neighbours_heard_by(j)))

    def adjacency(self, ids: tuple[int, ...]) -> np.ndarray:
        """``a[i, j] = 1`` when ``ids[i]`` hears ``ids[j]``."""
        index = {v: k for k, v in enumerate(ids)}
        a = np.zeros((len(ids), len(ids)))
        for v in ids:
            for u in self.neighbours_heard_by(v):
                a[index[v], index[u]] = 1.0
        return a


@dataclass(frozen=True)
class Obstacle:
    """A convex polytope obstacle.

    Inside is ``normals @ p <= offsets`` (all faces); outside means at
    least one face has ``normals[f] @ p > offsets[f]``.
    """

    name: str
    """Name from the mission file."""
    vertices: np.ndarray
    """Vertices, NED (m), shape (n, 3)."""
    normals: np.ndarray
    """Outward unit face normals, shape (F, 3)."""
    offsets: np.ndarray
    """Face offsets (m), shape (F,)."""

    def contains(self, p: np.ndarray, margin_m: float = 0.0) -> bool:
        """Whether point ``p`` lies inside the polytope with every face pushed out by ``margin_m``.

        Exact for ``margin_m = 0``. For a body's clearance use :meth:`configuration`: pushing the faces
        alone is not the Minkowski sum and grows spikes at sharp corners.
        """
        return bool(np.all(self.normals @ np.asarray(p, dtype=float) <= self.offsets + margin_m))

    def configuration(self, occupied: Box) -> GrownPolytope:
        """Reference points at which the box ``p + occupied`` touches the obstacle: the exact Minkowski sum.

        Parameters
        ----------
        occupied
            Space the checked body takes around its reference point (the vehicle box, or the
            formation's box around the leader).

        Returns
        -------
        GrownPolytope
            See :func:`ffcommon.minkowski.configuration_obstacle`.
        """
        return configuration_obstacle(self.vertices, self.normals, self.offsets, occupied)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min, max) of the vertices."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


@dataclass(frozen=True)
class Takeoff:
    """Take-off before the formation phase."""

    altitude_m: float
    """Hover altitude above ground (m, positive up; NED z = −altitude)."""
    climb_time_s: float
    """Time allowed to climb from the ground to the hover altitude (s)."""
    settle_time_s: float
    """Hover time before the formation phase starts (s)."""


@dataclass(frozen=True)
class FormationPhase:
    """From the hover points to the formation around the leader's formation point."""

    duration_s: float
    """Time to reach the formation (s); the paper's case study uses 5 s."""
    leader_position_m: np.ndarray
    """Leader's position at the end of the formation phase, NED (m)."""
    leader_yaw_rad: float
    """Leader's yaw at the end of the formation phase (rad)."""
    intervals: int
    """Polynomial intervals of the formation-phase plan."""


@dataclass(frozen=True)
class Waypoint:
    """A leader waypoint of the mission phase."""

    time_s: float
    """Time after the mission-phase start (s)."""
    position_m: np.ndarray
    """Leader position, NED (m)."""
    yaw_rad: float
    """Leader yaw (rad)."""


@dataclass(frozen=True)
class TargetArea:
    """The area every vehicle must hover in at the end (axis-aligned box)."""

    center_m: np.ndarray
    """Centre, NED (m)."""
    half_extent_m: np.ndarray
    """Half sizes along x, y, z (m)."""

    def contains(self, p: np.ndarray) -> bool:
        """Whether ``p`` lies in the box."""
        return bool(np.all(np.abs(np.asarray(p, dtype=float) - self.center_m) <= self.half_extent_m))


@dataclass(frozen=True)
class MissionPhase:
    """Leader through waypoints to the target; followers follow the observer."""

    waypoints: tuple[Waypoint, ...]
    """Leader waypoints, first at time 0 (= the formation point), strictly increasing times."""
    target: TargetArea
    """Where everybody hovers at the end."""
    hover_time_s: float
    """Hover at the target before landing (s)."""


@dataclass(frozen=True)
class PlannerSettings:
    """Settings of the MIQP minimum-snap planner (paper §IV)."""

    order: int
    """Polynomial degree n_p (the case study: 10)."""
    samples_per_interval: int
    """Collision-check instants n_k per interval (the case study: 11)."""
    vehicle_separation_m: np.ndarray
    """d_x, d_y, d_z: minimum centre-to-centre separation per axis between vehicles (m)."""
    obstacle_margin_m: float
    """Safety envelope added around the vehicle box for obstacle checks (m)."""
    tracking_error_bound_m: float
    """Tracking-error bound added to the formation box in the mission phase (m)."""
    position_weight: float
    """w_p: weight of ∫‖p⁽⁴⁾‖² dt."""
    yaw_weight: float
    """w_ψ: weight of ∫ψ̈² dt."""
    leader_weight: float
    """Weight of the leader's cost relative to a follower's in the formation phase."""
    mode: str
    """``"fast"`` or ``"exact"``."""
    solver: str
    """MIQP solver name for exact mode, as cvxpy spells it (``"SCIP"``)."""
    time_limit_s: float
    """Wall-time limit of one solve (s)."""
    mission_intervals: int
    """Polynomial intervals of the mission-phase plan (0: one per waypoint gap)."""
    workspace_min_m: np.ndarray
    """Lower corner of the allowed workspace, NED (m)."""
    workspace_max_m: np.ndarray
    """Upper corner of the allowed workspace, NED (m)."""


def formation_envelope(team: Team, vehicle: VehicleParams, planner: PlannerSettings) -> Box:
    """The box, relative to the leader's reference, that holds every vehicle of the formation (m).

    From the smallest to the largest formation offset on each axis (the leader's zero offset included),
    widened on every side by the vehicle box and ``planner.tracking_error_bound_m``; the obstacle margin is
    kept separately. A wedge or a line behind the leader gives a box that reaches back, not forward: it is
    not symmetric about the leader. The mission-phase planner keeps obstacles from this box, and the loader
    checks the waypoints with it.
    """
    offs = np.array([m.formation_offset_m for m in team.members])
    pad = vehicle.body_half_extent_m + planner.tracking_error_bound_m
    return Box(np.min(offs, axis=0) - pad, np.max(offs, axis=0) + pad)


@dataclass(frozen=True)
class Sinusoid3:
    """A per-axis sinusoid a_k sin(2π f_k t + φ_k)."""

    amplitude: np.ndarray
    """Amplitude per axis (N for forces in NED, N·m for moments in FRD)."""
    frequency_hz: np.ndarray
    """Frequency per axis (Hz)."""
    phase_rad: np.ndarray
    """Phase per axis (rad)."""

    def value(self, t: float) -> np.ndarray:
        """The sinusoid at time ``t`` (s)."""
        return self.amplitude * np.sin(2.0 * np.pi * self.frequency_hz * t + self.phase_rad)


@dataclass(frozen=True)
class Disturbances:
    """External force and moment applied by the simulator."""

    force: Sinusoid3
    """f_ext in NED (N)."""
    moment: Sinusoid3
    """μ_ext in FRD (N·m)."""


@dataclass(frozen=True)
class SensorNoise:
    """Sensor models of the simulator (all noise white Gaussian, seeded)."""

    accel_noise_std_m_s2: float
    """Accelerometer noise std (m/s²)."""
    accel_bias_std_m_s2: float
    """Std of the constant accelerometer bias drawn per vehicle (m/s²)."""
    gyro_noise_std_rad_s: float
    """Gyro noise std (rad/s)."""
    gyro_bias_std_rad_s: float
    """Std of the constant gyro bias drawn per vehicle (rad/s)."""
    position_noise_std_m: float
    """Position (mocap/estimator) noise std (m)."""
    velocity_noise_std_m_s: float
    """Velocity noise std (m/s)."""
    attitude_noise_std_rad: float
    """Attitude noise std, small-angle, per axis (rad)."""
    pose_latency_s: float
    """Latency of position/velocity/attitude (s); rounded to whole control periods."""
    rotor_speed_noise_std_rad_s: float
    """Rotor-speed measurement noise std (rad/s)."""


@dataclass(frozen=True)
class SimSettings:
    """Simulator and lockstep settings."""

    control_rate_hz: float
    """Rate of HIL_SENSOR and of the on-board control loop (Hz)."""
    physics_rate_hz: float
    """Integrator rate (Hz); a whole multiple of the control rate."""
    seed: int
    """Seed of every random draw in the simulator."""
    lost_timeout_s: float
    """Wall time a vehicle may stay silent in lockstep before it is declared lost (s)."""
    duration_s: float
    """Default simulated duration of a run (s)."""

    @property
    def control_period_s(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_rate_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.physics_rate_hz / self.control_rate_hz))


@dataclass(frozen=True)
class Reference:
    """An analytic reference for tracking benchmarks (the roulette curve, [14] eq. 51)."""

    kind: str
    """``"roulette"``."""
    radii_m: np.ndarray
    """r1..r6 (m)."""
    rates_rad_s: np.ndarray
    """k1..k3 (rad/s)."""
    center_m: np.ndarray
    """Centre of the curve, NED (m); z is the constant height."""
    yaw_rad: float
    """Constant yaw (rad)."""
    duration_s: float
    """Length of the benchmark (s)."""


@dataclass(frozen=True)
class Security:
    """Where the mission's keys live."""

    keystore: Path
    """Folder with MAVLink signing keys and zenoh credentials (relative paths are from the mission file)."""
    signing: bool
    """Whether the GCS links are signed (MAVLink 2 signing)."""


@dataclass(frozen=True)
class Mission:
    """A whole mission file, validated."""

    path: Path
    """The file it came from."""
    name: str
    """Short name; used in zenoh keys ``ff/<name>/agent/<i>/...`` (letters, digits, ``_``, ``-``)."""
    description: str
    """Free text."""
    sim: SimSettings
    """Simulator settings."""
    vehicle: VehicleParams
    """The vehicle model (one for the whole team)."""
    team: Team
    """Vehicles and endpoints."""
    graph: CommunicationGraph
    """Communication graph of the observer."""
    obstacles: tuple[Obstacle, ...]
    """Obstacles."""
    takeoff: Takeoff
    """Take-off settings."""
    formation: FormationPhase | None
    """Formation phase, if the mission has one."""
    mission_phase: MissionPhase | None
    """Mission phase, if the mission has one."""
    planner: PlannerSettings
    """Planner settings."""
    disturbances: Disturbances
    """External force and moment."""
    sensors: SensorNoise
    """Sensor models."""
    controller: ControllerConfig
    """Tracking-controller gains."""
    observer: ObserverConfig
    """Distributed-observer gains."""
    reference: Reference | None
    """Analytic reference for tracking benchmarks, if any."""
    security: Security
    """Keys."""


# --------------------------------------------------------------------------
# Loader
# --------------------------------------------------------------------------
def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file.

    Raises
    ------
    MissionError
        Naming the file, the field and what is wrong.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(str(p), "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(str(p), "", f"cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(str(p), "", f"not valid TOML: {exc}") from None
    return parse_mission(data, p)


def parse_mission(data: dict, path: Path) -> Mission:
    """Validate already-parsed TOML ``data`` that came from ``path``."""
    root = TableReader(str(path), "", data)
    head = root.table_reader("mission")
    name = head.str("name")
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise head.error("name", f"use letters, digits, '_' or '-' only (it becomes a zenoh key), got {shown(name)}")
    if len(name.encode("utf-8")) > MAX_NAME_BYTES:
        raise head.error("name", f"at most {MAX_NAME_BYTES} bytes in UTF-8 (the trajectory files carry it), "
                                 f"got {len(name.encode('utf-8'))}: {shown(name)}")
    description = head.str("description", "")
    head.finish()

    sim = _parse_sim(root.table_reader("sim"))
    vehicle = _parse_vehicle(root.table_reader("vehicle"))
    team = _parse_team(root.table_reader("team"))
    graph = _parse_graph(root.table_reader("graph", required=len(team.members) > 1), team)
    obstacles = tuple(_parse_obstacle(t) for t in root.array_of_tables("obstacles", required=False))
    names = [o.name for o in obstacles]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise MissionError(str(path), f"obstacles[{i}].name", f"duplicate obstacle name {shown(n)}")
    takeoff = _parse_takeoff(root.table_reader("takeoff", required=False))
    formation = _parse_formation(root.table_reader("formation_phase")) if root.has("formation_phase") else None
    if not root.has("formation_phase"):
        root.raw("formation_phase", None)
    mission_phase = _parse_mission_phase(root.table_reader("mission_phase")) if root.has("mission_phase") else None
    if not root.has("mission_phase"):
        root.raw("mission_phase", None)
    planner = _parse_planner(root.table_reader("planner", required=False))
    disturbances = _parse_disturbances(root.table_reader("disturbances", required=False))
    sensors = _parse_sensors(root.table_reader("sensors", required=False))
    controller = parse_controller(root.table_reader("controller", required=False))
    observer = parse_observer(root.table_reader("observer", required=False))
    reference = _parse_reference(root.table_reader("reference")) if root.has("reference") else None
    if not root.has("reference"):
        root.raw("reference", None)
    security = _parse_security(root.table_reader("security", required=False), path)
    root.finish()

    _check_cross_fields(path, team, vehicle, takeoff, formation, mission_phase, planner, obstacles)
    return Mission(path=path, name=name, description=description, sim=sim, vehicle=vehicle, team=team,
                   graph=graph, obstacles=obstacles, takeoff=takeoff, formation=formation,
                   mission_phase=mission_phase, planner=planner, disturbances=disturbances,
                   sensors=sensors, controller=controller, observer=observer, reference=reference,
                   security=security)


def _parse_sim(t: TableReader) -> SimSettings:
    control = t.float("control_rate_hz", 250.0, minimum=MIN_CONTROL_RATE_HZ, maximum=10000.0)
    physics = t.float("physics_rate_hz", 1000.0, positive=True, maximum=100000.0)
    ratio = physics / control
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise t.error("physics_rate_hz", f"must be a whole multiple of control_rate_hz ({control}), got {physics}")
    if physics < 1000.0:
        raise t.error("physics_rate_hz", f"must be ≥ 1000 Hz for the RK4 integrator, got {physics}")
    out = SimSettings(control_rate_hz=control, physics_rate_hz=physics, seed=t.int("seed", 1, minimum=0),
                      lost_timeout_s=t.float("lost_timeout_s", 2.0, positive=True),
                      duration_s=t.float("duration_s", 30.0, positive=True, maximum=MAX_SIM_DURATION_S))
    t.finish()
    return out


def _parse_vehicle(t: TableReader) -> VehicleParams:
    v = VehicleParams(
        mass_kg=t.float("mass_kg", positive=True),
        arm_length_m=t.float("arm_length_m", positive=True),
        inertia_kg_m2=t.vector("inertia_kg_m2", 3, positive=True),
        rotor_inertia_kg_m2=t.float("rotor_inertia_kg_m2", minimum=0.0),
        thrust_coefficient=t.float("thrust_coefficient", positive=True),
        torque_coefficient=t.float("torque_coefficient", positive=True),
        motor_time_constant_s=t.float("motor_time_constant_s", positive=True),
        rotor_speed_min_rad_s=t.float("rotor_speed_min_rad_s", minimum=0.0),
        rotor_speed_max_rad_s=t.float("rotor_speed_max_rad_s", positive=True),
        rotor_drag_coefficient=t.float("rotor_drag_coefficient", 0.0, minimum=0.0),
        body_half_extent_m=t.vector("body_half_extent_m", 3, positive=True),
        max_tilt_rad=t.float("max_tilt_rad", 1.2, positive=True, maximum=1.5),
        max_body_rate_rad_s=t.float("max_body_rate_rad_s", 10.0, positive=True),
    )
    if v.rotor_speed_min_rad_s >= v.rotor_speed_max_rad_s:
        raise t.error("rotor_speed_min_rad_s", "must be below rotor_speed_max_rad_s")
    j = v.inertia_kg_m2
    if j[0] + j[1] < j[2] or j[1] + j[2] < j[0] or j[0] + j[2] < j[1]:
        raise t.error("inertia_kg_m2", f"violates the triangle inequality of a rigid body: {list(j)}")
    if v.thrust_to_weight <= 1.0:
        raise t.error("rotor_speed_max_rad_s",
                      f"thrust-to-weight ratio is {v.thrust_to_weight:.2f}: the vehicle cannot lift itself")
    t.finish()
    return v


def _ip_address(t: TableReader, key: str, default: str) -> str:
    """An IPv4/IPv6 address literal (certificates name agents by IP), or ``default``."""
    text = t.str(key, default)
    try:
        ipaddress.ip_address(text)
    except ValueError:
        raise t.error(key, f"{shown(text)} is not an IP address (write e.g. \"10.0.0.2\")") from None
    return text


def _parse_team(t: TableReader) -> Team:
    leader = t.int("leader", minimum=1, maximum=250)
    host = t.str("host", "127.0.0.1")
    hil_base = t.int("hil_base_port", 14600, minimum=1024, maximum=65000)
    gcs_base = t.int("gcs_base_port", 14700, minimum=1024, maximum=65000)
    zenoh_base = t.int("zenoh_base_port", 17400, minimum=1024, maximum=65000)
    members: list[TeamMember] = []
    for vt in t.array_of_tables("vehicle"):
        vid = vt.int("id", minimum=1, maximum=250)
        offset = vt.vector("formation_offset_m", 3, np.zeros(3).tolist())
        m = TeamMember(
            id=vid,
            initial_position_m=vt.vector("initial_position_m", 3),
            initial_yaw_rad=vt.float("initial_yaw_rad", 0.0, minimum=-np.pi, maximum=np.pi),
            formation_offset_m=offset,
            formation_offset_yaw_rad=vt.float("formation_offset_yaw_rad", 0.0, minimum=-np.pi, maximum=np.pi),
            hil_port=vt.int("hil_port", hil_base + vid, minimum=1024, maximum=65535),
            gcs_port=vt.int("gcs_port", gcs_base + vid, minimum=1024, maximum=65535),
            zenoh_port=vt.int("zenoh_port", zenoh_base + vid, minimum=1024, maximum=65535),
            host=_ip_address(vt, "host", host),
        )
        if m.initial_position_m[2] > 0.0:
            raise vt.error("initial_position_m", f"z = {m.initial_position_m[2]} is below the ground (NED: z ≤ 0)")
        vt.finish()
        members.append(m)
    ids = [m.id for m in members]
    for i, vid in enumerate(ids):
        if ids.index(vid) != i:
            raise t.error(f"vehicle[{i}].id", f"duplicate vehicle id {vid}")
    if leader not in ids:
        raise t.error("leader", f"names vehicle {leader}, which is not in team.vehicle (ids {ids})")
    lead = members[ids.index(leader)]
    if np.any(lead.formation_offset_m != 0.0) or lead.formation_offset_yaw_rad != 0.0:
        raise t.error(f"vehicle[{ids.index(leader)}].formation_offset_m", "the leader's formation offset must be zero")
    ports: dict[int, str] = {}
    for i, m in enumerate(members):
        for kind in ("hil_port", "gcs_port", "zenoh_port"):
            port = getattr(m, kind)
            if port in ports:
                raise t.error(f"vehicle[{i}].{kind}", f"port {port} is already used by {ports[port]}")
            ports[port] = f"vehicle {m.id} {kind}"
    t.finish()
    return Team(leader=leader, members=tuple(members), host=host)


def _parse_graph(t: TableReader, team: Team) -> CommunicationGraph:
    """Edges plus the paper's assumptions (§V): the leader sends to at least one
    follower and hears no one; the follower graph is undirected and connected."""
    if not t.table and len(team.members) == 1:
        return CommunicationGraph(leader=team.leader, edges=())
    raw = t.raw("edges")
    if not isinstance(raw, list):
        raise t.error("edges", "expected a list of [a, b] pairs")
    ids = set(team.ids)
    edges: list[tuple[int, int]] = []
    for k, e in enumerate(raw):
        if (not isinstance(e, list) or len(e) != 2 or any(isinstance(x, bool) or not isinstance(x, int) for x in e)):
            raise t.error(f"edges[{k}]", f"expected a pair of vehicle ids, got {shown(e)}")
        a, b = e
        for x in (a, b):
            if x not in ids:
                raise t.error(f"edges[{k}]", f"names vehicle {x}, which is not in team.vehicle (ids {sorted(ids)})")
        if a == b:
            raise t.error(f"edges[{k}]", f"self-loop on vehicle {a}")
        if b == team.leader:
            raise t.error(f"edges[{k}]", f"the leader ({team.leader}) hears no one: write the edge as [{team.leader}, {a}]")
        pair = (a, b) if a == team.leader else (min(a, b), max(a, b))
        if pair in edges:
            raise t.error(f"edges[{k}]", f"duplicate edge {list(e)}")
        edges.append(pair)
    t.finish()
    graph = CommunicationGraph(leader=team.leader, edges=tuple(edges))
    followers = team.followers
    if followers and not any(a == team.leader for a, _ in edges):
        raise t.error("edges", f"the leader ({team.leader}) must send to at least one follower")
    if len(followers) > 1:
        seen = {followers[0]}
        frontier = [followers[0]]
        while frontier:
            v = frontier.pop()
            for a, b in edges:
                if team.leader in (a, b):
                    continue
                for u, w in ((a, b), (b, a)):
                    if u == v and w not in seen:
                        seen.add(w)
                        frontier.append(w)
        missing = sorted(set(followers) - seen)
        if missing:
            raise t.error("edges", f"the follower graph is not connected: vehicles {missing} cannot reach vehicle {followers[0]} through followers")
    return graph


def _parse_obstacle(t: TableReader) -> Obstacle:
    name = t.str("name")
    if not name or len(name) > MAX_OBSTACLE_NAME_CHARS or not name.isprintable():
        raise t.error("name", f"1..{MAX_OBSTACLE_NAME_CHARS} printable characters, got {shown(name)}")
    if t.has("box_min_m") or t.has("box_max_m"):
        lo = t.vector("box_min_m", 3)
        hi = t.vector("box_max_m", 3)
        if np.any(hi <= lo):
            raise t.error("box_max_m", f"must exceed box_min_m on every axis ({list(lo)} vs {list(hi)})")
        verts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        normals = np.vstack([np.eye(3), -np.eye(3)])
        offsets = np.concatenate([hi, -lo])
        if t.has("vertices_m"):
            raise t.error("vertices_m", "give either box_min_m/box_max_m or vertices_m, not both")
    else:
        verts = np.array(t.matrix("vertices_m", 3))
        if len(verts) < 4:
            raise t.error("vertices_m", f"a polytope needs at least 4 vertices, got {len(verts)}")
        try:
            hull = ConvexHull(verts)
        except QhullError:
            raise t.error("vertices_m", "the vertices are degenerate (coplanar or repeated): no volume") from None
        inside = sorted(set(range(len(verts))) - set(hull.vertices.tolist()))
        if inside:
            raise t.error("vertices_m", f"the polytope is not convex: vertices {inside} lie inside the hull of the others")
        eq = hull.equations  # n·x + d ≤ 0 inside, n unit
        normals_l: list[np.ndarray] = []
        offsets_l: list[float] = []
        for n, d in zip(eq[:, :3], eq[:, 3]):
            if any(np.allclose(n, m, atol=1e-9) and abs(-d - o) < 1e-9 for m, o in zip(normals_l, offsets_l)):
                continue
            normals_l.append(n)
            offsets_l.append(-d)
        normals, offsets = np.array(normals_l), np.array(offsets_l)
    t.finish()
    for a in (verts, normals, offsets):
        a.setflags(write=False)
    return Obstacle(name=name, vertices=verts, normals=normals, offsets=offsets)


def _parse_takeoff(t: TableReader) -> Takeoff:
    alt_lo, alt_hi = TAKEOFF_ALTITUDE_RANGE_M
    climb_lo, climb_hi = CLIMB_TIME_RANGE_S
    out = Takeoff(altitude_m=t.float("altitude_m", 4.0, minimum=alt_lo, maximum=alt_hi),
                  climb_time_s=t.float("climb_time_s", 4.0, minimum=climb_lo, maximum=climb_hi),
                  settle_time_s=t.float("settle_time_s", 2.0, minimum=0.0, maximum=MAX_HOLD_TIME_S))
    t.finish()
    return out


def _parse_formation(t: TableReader) -> FormationPhase:
    duration = t.float("duration_s", minimum=MIN_PHASE_DURATION_S, maximum=MAX_PHASE_DURATION_S)
    out = FormationPhase(duration_s=duration,
                         leader_position_m=t.vector("leader_position_m", 3),
                         leader_yaw_rad=t.float("leader_yaw_rad", 0.0, minimum=-np.pi, maximum=np.pi),
                         intervals=t.int("intervals", 1, minimum=1, maximum=50))
    t.finish()
    return out


def _parse_mission_phase(t: TableReader) -> MissionPhase:
    wps: list[Waypoint] = []
    for wt in t.array_of_tables("waypoint"):
        wps.append(Waypoint(time_s=wt.float("time_s", minimum=0.0, maximum=MAX_PHASE_DURATION_S),
                            position_m=wt.vector("position_m", 3),
                            yaw_rad=wt.float("yaw_rad", 0.0, minimum=-np.pi, maximum=np.pi)))
        wt.finish()
    if len(wps) < 2:
        raise t.error("waypoint", f"needs at least 2 waypoints (start and end), got {len(wps)}")
    if wps[0].time_s != 0.0:
        raise t.error("waypoint[0].time_s", "the first waypoint is the mission-phase start: time_s = 0")
    for i in range(1, len(wps)):
        if wps[i].time_s <= wps[i - 1].time_s:
            raise t.error(f"waypoint[{i}].time_s", f"times must increase strictly ({wps[i - 1].time_s} then {wps[i].time_s})")
    tt = t.table_reader("target")
    target = TargetArea(center_m=tt.vector("center_m", 3), half_extent_m=tt.vector("half_extent_m", 3, positive=True))
    tt.finish()
    if not target.contains(wps[-1].position_m):
        raise t.error("target.center_m", "the last waypoint is not inside the target area")
    hover = t.float("hover_time_s", 3.0, minimum=0.0, maximum=MAX_HOLD_TIME_S)
    out = MissionPhase(waypoints=tuple(wps), target=target, hover_time_s=hover)
    t.finish()
    return out


def _parse_planner(t: TableReader) -> PlannerSettings:
    lo = t.vector("workspace_min_m", 3, [-100.0, -100.0, -20.0])
    hi = t.vector("workspace_max_m", 3, [100.0, 100.0, 0.0])
    if np.any(hi <= lo):
        raise t.error("workspace_max_m", f"must exceed workspace_min_m on every axis ({list(lo)} vs {list(hi)})")
    out = PlannerSettings(
        order=t.int("order", 10, minimum=5, maximum=15),
        samples_per_interval=t.int("samples_per_interval", 11, minimum=2, maximum=200),
        vehicle_separation_m=t.vector("vehicle_separation_m", 3, [1.0, 1.0, 1.0], positive=True),
        obstacle_margin_m=t.float("obstacle_margin_m", 0.1, minimum=0.0),
        tracking_error_bound_m=t.float("tracking_error_bound_m", 0.2, minimum=0.0),
        position_weight=t.float("position_weight", 1.0, positive=True),
        yaw_weight=t.float("yaw_weight", 1.0, positive=True),
        leader_weight=t.float("leader_weight", 3.0, positive=True),
        mode=t.str("mode", "fast", choices=("fast", "exact")),
        solver=t.str("solver", "SCIP"),
        time_limit_s=t.float("time_limit_s", 60.0, positive=True, maximum=MAX_SOLVE_TIME_S),
        mission_intervals=t.int("mission_intervals", 0, minimum=0, maximum=100),
        workspace_min_m=lo,
        workspace_max_m=hi,
    )
    t.finish()
    return out


def _parse_sinusoid(t: TableReader, unit: str) -> Sinusoid3:
    out = Sinusoid3(amplitude=t.vector(f"amplitude_{unit}", 3, [0.0, 0.0, 0.0]),
                    frequency_hz=t.vector("frequency_hz", 3, [0.0, 0.0, 0.0], minimum=0.0),
                    phase_rad=t.vector("phase_rad", 3, [0.0, 0.0, 0.0]))
    t.finish()
    return out


def _parse_disturbances(t: TableReader) -> Disturbances:
    out = Disturbances(force=_parse_sinusoid(t.table_reader("force", required=False), "n"),
                       moment=_parse_sinusoid(t.table_reader("moment", required=False), "nm"))
    t.finish()
    return out


def _parse_sensors(t: TableReader) -> SensorNoise:
    out = SensorNoise(
        accel_noise_std_m_s2=t.float("accel_noise_std_m_s2", 0.0, minimum=0.0),
        accel_bias_std_m_s2=t.float("accel_bias_std_m_s2", 0.0, minimum=0.0),
        gyro_noise_std_rad_s=t.float("gyro_noise_std_rad_s", 0.0, minimum=0.0),
        gyro_bias_std_rad_s=t.float("gyro_bias_std_rad_s", 0.0, minimum=0.0),
        position_noise_std_m=t.float("position_noise_std_m", 0.0, minimum=0.0),
        velocity_noise_std_m_s=t.float("velocity_noise_std_m_s", 0.0, minimum=0.0),
        attitude_noise_std_rad=t.float("attitude_noise_std_rad", 0.0, minimum=0.0),
        pose_latency_s=t.float("pose_latency_s", 0.0, minimum=0.0, maximum=1.0),
        rotor_speed_noise_std_rad_s=t.float("rotor_speed_noise_std_rad_s", 0.0, minimum=0.0),
    )
    t.finish()
    return out


def _parse_reference(t: TableReader) -> Reference:
    out = Reference(kind=t.str("kind", choices=("roulette",)),
                    radii_m=t.vector("radii_m", 6), rates_rad_s=t.vector("rates_rad_s", 3),
                    center_m=t.vector("center_m", 3), yaw_rad=t.float("yaw_rad", 0.0),
                    duration_s=t.float("duration_s", positive=True, maximum=MAX_SIM_DURATION_S))
    t.finish()
    return out


def _parse_security(t: TableReader, path: Path) -> Security:
    store = Path(t.str("keystore", f"keys/{path.stem}"))
    if not store.is_absolute():
        store = path.parent / store
    out = Security(keystore=store, signing=t.bool("signing", True))
    t.finish()
    return out


class _ObstacleCheck:
    """Fixed points against the obstacles grown exactly by one box and the margin (the planner's point rule).

    The same test as the planner's pre-solve point check (:func:`ffcommon.minkowski.point_intrusion` on the
    Minkowski sum of each obstacle and the reflected box, plus ``planner.obstacle_margin_m`` beyond every
    facet), so the loader refuses exactly the fixed points the planner would refuse.
    """

    def __init__(self, path: Path, obstacles: tuple[Obstacle, ...], box: Box, margin_m: float, what: str) -> None:
        self.path = path
        self.obstacles = obstacles
        self.box = box
        self.margin_m = margin_m
        self.what = what
        self._limits: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(obstacles)

    def first_intrusion(self, p: np.ndarray) -> tuple[Obstacle, Intrusion] | None:
        """The first obstacle (mission order) within the margin of ``p``, and the way out."""
        for k, o in enumerate(self.obstacles):
            grown = self._limits[k]
            if grown is None:
                c = o.configuration(self.box)
                grown = self._limits[k] = (c.normals, c.offsets_m + self.margin_m)
            hit = point_intrusion(grown[0], grown[1], p)
            if hit is not None:
                return o, hit
        return None

    def require_clear(self, field: str, subject: str, p: np.ndarray, note: str = "",
                      shown: np.ndarray | None = None) -> None:
        """Raise :class:`MissionError` on ``field`` when ``subject`` at ``p`` lies within an obstacle's margin.

        Parameters
        ----------
        field
            Dotted mission field the error names.
        subject
            What the point is, in words (``"waypoint[1]"``).
        p
            The checked point, NED (m).
        note
            Words written after the point (how it was derived).
        shown
            The point written in the message, when it differs from ``p``.
        """
        found = self.first_intrusion(p)
        if found is None:
            return
        o, hit = found
        lo, hi = self.box.min_m, self.box.max_m
        extent = box_extent(lo, hi)
        where = vec(p if shown is None else shown)
        raise MissionError(str(self.path), field,
                           f"{subject} at {where}{note} is inside obstacle {o.name!r} grown by {self.what} "
                           f"({extent}) and the {num(self.margin_m)} m margin (planner.obstacle_margin_m): "
                           f"move it at least {num(hit.move_m)} m {direction(hit.direction)}")


def _check_cross_fields(path: Path, team: Team, vehicle: VehicleParams, takeoff: Takeoff,
                        formation: FormationPhase | None, mission_phase: MissionPhase | None,
                        planner: PlannerSettings, obstacles: tuple[Obstacle, ...]) -> None:
    """Checks that span tables: fixed points clear of obstacles, formation separations, the first waypoint.

    A vehicle's fixed points (where it stands, its hover point after take-off, its formation point) are
    checked with the vehicle box, the leader's waypoints with the whole formation's box
    (:func:`formation_envelope`), both plus ``planner.obstacle_margin_m`` beyond the exact growth: the
    rule of the planner's own point checks.
    """
    alone = _ObstacleCheck(path, obstacles, vehicle.body_box, planner.obstacle_margin_m, "the vehicle box")
    for i, m in enumerate(team.members):
        alone.require_clear(f"team.vehicle[{i}].initial_position_m", f"vehicle {m.id}'s start",
                            m.initial_position_m + np.array([0.0, 0.0, -1e-3]), shown=m.initial_position_m)
    for i, m in enumerate(team.members):
        alone.require_clear(f"team.vehicle[{i}].initial_position_m", f"vehicle {m.id}'s hover point",
                            np.array([m.initial_position_m[0], m.initial_position_m[1], -takeoff.altitude_m]),
                            note=f" (above its start, at takeoff.altitude_m {num(takeoff.altitude_m)} m)")
    if formation is not None:
        for m in team.members:
            alone.require_clear("formation_phase.leader_position_m", f"vehicle {m.id}'s formation point",
                                formation.leader_position_m + m.formation_offset_m,
                                note=f" (leader_position_m + its formation offset {vec(m.formation_offset_m)})")
        offs = [m.formation_offset_m for m in team.members]
        sep = planner.vehicle_separation_m
        for a in range(len(offs)):
            for b in range(a + 1, len(offs)):
                if np.all(np.abs(offs[a] - offs[b]) < sep):
                    raise MissionError(str(path), f"team.vehicle[{b}].formation_offset_m",
                                       f"vehicles {team.members[a].id} and {team.members[b].id} are closer in formation "
                                       f"than planner.vehicle_separation_m {list(sep)} on every axis")
    if mission_phase is not None:
        team_box = _ObstacleCheck(path, obstacles, formation_envelope(team, vehicle, planner),
                                  planner.obstacle_margin_m, "the formation's box around the leader")
        for k, w in enumerate(mission_phase.waypoints):
            team_box.require_clear(f"mission_phase.waypoint[{k}].position_m", f"waypoint[{k}]", w.position_m)
        if formation is not None and not np.allclose(mission_phase.waypoints[0].position_m, formation.leader_position_m):
            raise MissionError(str(path), "mission_phase.waypoint[0].position_m",
                               "the first mission waypoint must equal formation_phase.leader_position_m")
