"""The simulated world: N quadrotors, the mission's obstacles, disturbances, sensors and contacts.

One :class:`World` holds the state of every vehicle in one ``(N, 17)``
array (layout in :mod:`simlink.dynamics`) and advances all of them by one
control period per :meth:`World.step` with one numba call (``substeps``
RK4 steps at ``sim.physics_rate_hz``), then checks contacts in continuous
time over that period (:mod:`simlink.collision`) and draws the sensor noise
of the new instant (:mod:`simlink.sensors`). Contacts are reported, never
corrected.

Typical use (a lockstep loop, an in-process benchmark)::

    world = World(mission)
    world.set_initial_state(1, [0, 0, -4], hover=True)
    while world.time_s < 10.0:
        m = world.sensors(1)               # what the flight controller sees now
        world.step({1: controller(m)}, {1: True})
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ffcommon.measurement import Measurement
from ffcommon.mission import Mission
from simlink import collision as col
from simlink import dynamics as dyn
from simlink import sensors as sen
from simlink.errors import InvalidInputError, UnknownVehicleError

_NOISE_BLOCK: int = 250
"""Control instants of sensor noise drawn per generator call."""

SensorSample = Measurement
"""What :meth:`World.sensors` returns (re-export of :class:`ffcommon.measurement.Measurement`)."""


@dataclass(frozen=True)
class VehicleState:
    """Ground truth of one vehicle at one instant."""

    vehicle_id: int
    """MAVLink system id."""
    time_s: float
    """Simulation time (s)."""
    position_ned: np.ndarray
    """Position of the centre of mass (m), NED."""
    velocity_ned: np.ndarray
    """Velocity (m/s), NED."""
    quaternion: np.ndarray
    """Attitude [w, x, y, z], body (FRD) to NED, unit norm."""
    body_rates_frd: np.ndarray
    """Body rates Ω (rad/s), FRD."""
    rotor_speeds_rad_s: np.ndarray
    """Rotor speeds ω (rad/s), rotors 1..4 in PX4 quad_x order."""
    acceleration_ned: np.ndarray
    """v̇ (m/s²), NED (zero while landed: the ground holds the vehicle)."""
    angular_acceleration_frd: np.ndarray
    """Ω̇ (rad/s²), FRD (zero while landed)."""
    landed: bool
    """Whether the ground holds the vehicle (z = 0, net force not lifting it)."""
    armed: bool
    """Whether its motors are armed (disarmed: commanded rotor speed 0)."""


@dataclass(frozen=True)
class Collision:
    """One contact event, from first overlap to the end of the contact (debounced)."""

    time_s: float
    """Time of first overlap (s), interpolated inside the physics step."""
    kind: str
    """``"obstacle"`` (vehicle box against a polytope), ``"vehicle"`` (separation box of two
    vehicles) or ``"ground"`` (a touch-down faster than the world's ``crash_speed_m_s``)."""
    a: int
    """Vehicle id (the lower id for a vehicle pair)."""
    b: int | str
    """The other vehicle's id, the obstacle's name, or ``"ground"``."""
    depth_m: float
    """Largest penetration depth seen so far over the contact (m); 0 for ``"ground"``."""
    end_time_s: float
    """End of the last control period in which the overlap was seen (s)."""
    speed_m_s: float = 0.0
    """Speed at first contact (m/s): of the vehicle (obstacle), of one vehicle relative to the
    other (vehicle pair), downward at touch-down (ground); averaged over that physics step."""


class World:
    """N vehicles of one mission, with obstacles, disturbances, sensors and contact checks.

    Parameters
    ----------
    mission
        The validated mission: vehicle model, team, obstacles, disturbances,
        sensors, sim rates and seed, planner separations.
    vehicle_ids
        Ids to simulate (default: the whole team, in file order). Ids that are
        not team members start on the ground at ``(-5, 3 k, 0)`` (k = 0, 1, ...);
        move them with :meth:`set_initial_state`.
    seed
        Overrides ``mission.sim.seed`` for the sensor noise.
    collision_debounce_s
        A pair must stay clear this long before a new contact of the same pair
        counts as a new event (s).
    crash_speed_m_s
        A touch-down faster than this (m/s, downward) is reported as a
        ``"ground"`` collision; slower ones are landings.

    Notes
    -----
    Every vehicle starts on the ground at its team ``initial_position_m`` and
    ``initial_yaw_rad``, disarmed, rotors stopped, command zero.
    """

    def __init__(self, mission: Mission, vehicle_ids: Sequence[int] | None = None, *, seed: int | None = None,
                 collision_debounce_s: float = 0.2, crash_speed_m_s: float = 2.0) -> None:
        self.mission = mission
        ids = tuple(int(v) for v in (mission.team.ids if vehicle_ids is None else vehicle_ids))
        if not ids:
            raise InvalidInputError("vehicle_ids", "the world needs at least one vehicle")
        if len(set(ids)) != len(ids):
            raise InvalidInputError("vehicle_ids", f"duplicate ids in {list(ids)}")
        self.vehicle_ids: tuple[int, ...] = ids
        self._index = {v: i for i, v in enumerate(ids)}
        n = len(ids)
        sim = mission.sim
        self.control_period_s: float = sim.control_period_s
        self.substeps: int = sim.substeps
        self.physics_step_s: float = self.control_period_s / self.substeps
        self.collision_debounce_s = float(collision_debounce_s)
        self.crash_speed_m_s = float(crash_speed_m_s)
        self._vehicle = mission.vehicle
        self._model = dyn.model_arrays(mission.vehicle, mission.disturbances)
        self._obstacles = col.pack_obstacles(mission.obstacles)
        self._half_extent = np.ascontiguousarray(mission.vehicle.body_half_extent_m, dtype=float)
        self._separation = np.ascontiguousarray(mission.planner.vehicle_separation_m, dtype=float)
        self._w_min = mission.vehicle.rotor_speed_min_rad_s
        self._w_span = mission.vehicle.rotor_speed_max_rad_s - self._w_min

        self._k = 0
        # These buffers are only ever updated in place: the read-only views handed out by
        # state_array() and friends stay current (the ground-truth log relies on it).
        self._y = np.zeros((n, dyn.STATE_SIZE))
        self._u = np.zeros((n, 4))
        self._armed = np.zeros(n, dtype=bool)
        self._landed = np.zeros(n, dtype=bool)
        self._touchdown = np.zeros(n)
        self._omega_c = np.zeros((n, 4))
        self._extra = np.zeros((n, 6))
        self._acc = np.zeros((n, 6))
        self._traj = np.zeros((n, self.substeps + 1, 3))
        n_obs = len(mission.obstacles)
        self._obs_entry = np.full((n, n_obs), np.nan)
        self._obs_depth = np.zeros((n, n_obs))
        self._pair_entry = np.full((n, n), np.nan)
        self._pair_depth = np.zeros((n, n))
        self._minima = np.array([np.inf, np.inf])
        self.collisions: list[Collision] = []
        self._open: dict[tuple[str, int, int], int] = {}
        self._last_seen: dict[tuple[str, int, int], float] = {}

        self._sensor_model = sen.sensor_model(mission.sensors, self.control_period_s)
        base_seed = sim.seed if seed is None else int(seed)
        self.seed: int = base_seed
        self._rngs = [sen.vehicle_rng(base_seed, v) for v in ids]
        self._biases = np.vstack([sen.draw_biases(r, self._sensor_model) for r in self._rngs])
        # Noise is drawn in blocks of _NOISE_BLOCK instants per vehicle (one generator call per
        # vehicle per block instead of per step); row k of a block is instant k of that block.
        self._noise_block = np.zeros((n, _NOISE_BLOCK, sen.NOISE_SIZE))
        self._noise_row = _NOISE_BLOCK
        self._noise = self._noise_block[:, 0, :]
        self._draw_noise()
        self._delay = sen.PoseDelayLine(n, self._sensor_model.latency_periods)
        self._meas = np.zeros((n, sen.OUTPUT_SIZE))

        extra_k = 0
        members = {m.id: m for m in mission.team.members}
        for i, v in enumerate(ids):
            m = members.get(v)
            if m is not None:
                y = dyn.initial_state(m.initial_position_m, m.initial_yaw_rad)
            else:
                y = dyn.initial_state([-5.0, 3.0 * extra_k, 0.0])
                extra_k += 1
            self._y[i] = y
            self._landed[i] = y[2] >= 0.0
            self._delay.reset(i, y)
        self._refresh_derivatives()
        self._compose()

    # ------------------------------------------------------------------ set-up
    @property
    def time_s(self) -> float:
        """Simulation time (s): control periods stepped times the control period."""
        return self._k * self.control_period_s

    @property
    def steps(self) -> int:
        """Control periods stepped so far."""
        return self._k

    def index_of(self, vehicle_id: int) -> int:
        """Row of ``vehicle_id`` in the world's arrays."""
        try:
            return self._index[vehicle_id]
        except (KeyError, TypeError):
            raise UnknownVehicleError(vehicle_id, self.vehicle_ids) from None

    def set_initial_state(self, vehicle_id: int, position_ned: np.ndarray, yaw_rad: float = 0.0,
                          velocity_ned: np.ndarray | None = None, hover: bool = False, *,
                          quaternion: np.ndarray | None = None, body_rates_frd: np.ndarray | None = None) -> None:
        """Place a vehicle: level with zero body rates unless ``quaternion`` / ``body_rates_frd`` say otherwise.

        Parameters
        ----------
        vehicle_id
            Which vehicle.
        position_ned
            Position (m, NED); z must be ≤ 0 (z = 0 is the ground).
        yaw_rad
            Heading (rad).
        velocity_ned
            Velocity (m/s, NED); default zero.
        hover
            ``True``: rotors at the hover speed, armed, command held at the
            hover command, so the vehicle stays airborne in equilibrium
            (for tests and benchmarks that start in the air). ``False``:
            rotors stopped, disarmed, command zero.
        quaternion
            Attitude [w, x, y, z] body-to-NED (normalised here); replaces
            ``yaw_rad``. A vehicle on the ground is levelled by the ground
            contact at the first step.
        body_rates_frd
            Body rates Ω (rad/s, FRD); default zero.
        """
        i = self.index_of(vehicle_id)
        p = self._vector("position_ned", position_ned, 3)
        if p[2] > 0.0:
            raise InvalidInputError("position_ned", f"z = {p[2]} is below the ground (NED: z ≤ 0)")
        v = None if velocity_ned is None else self._vector("velocity_ned", velocity_ned, 3)
        if not math.isfinite(yaw_rad):
            raise InvalidInputError("yaw_rad", f"not finite: {yaw_rad}")
        w = self._vehicle.hover_rotor_speed_rad_s if hover else 0.0
        y = dyn.initial_state(p, yaw_rad, v, w)
        if quaternion is not None:
            q = self._vector("quaternion", quaternion, 4)
            if np.linalg.norm(q) < 1e-9:
                raise InvalidInputError("quaternion", "zero quaternion")
            y[dyn.QUAT] = q / np.linalg.norm(q)
        if body_rates_frd is not None:
            y[dyn.RATES] = self._vector("body_rates_frd", body_rates_frd, 3)
        self._y[i] = y
        if hover:
            self._u[i] = (w - self._w_min) / self._w_span
            self._armed[i] = True
        else:
            self._u[i] = 0.0
            self._armed[i] = False
        self._landed[i] = p[2] >= 0.0 and not (v is not None and v[2] < 0.0) and not hover
        self._update_omega_c()
        self._delay.reset(i, y)
        self._refresh_derivatives()
        self._compose()

    def set_external_wrench(self, vehicle_id: int, force_ned: np.ndarray, moment_frd: np.ndarray) -> None:
        """Set an extra constant external force (N, NED) and moment (N·m, FRD), added to the mission's sinusoids."""
        i = self.index_of(vehicle_id)
        self._extra[i, :3] = self._vector("force_ned", force_ned, 3)
        self._extra[i, 3:] = self._vector("moment_frd", moment_frd, 3)

    # ------------------------------------------------------------------ stepping
    def step(self, commands: Mapping[int, np.ndarray], armed: Mapping[int, bool]) -> None:
        """Advance the world by one control period.

        Parameters
        ----------
        commands
            Normalised motor commands u ∈ [0, 1] (``(4,)``, rotors 1..4, clipped)
            per vehicle id; absent vehicles keep their last command.
        armed
            Armed flag per vehicle id; absent vehicles keep their last flag.
        """
        index = self._index
        for vid, u in commands.items():
            i = index.get(vid)
            if i is None:
                raise UnknownVehicleError(vid, self.vehicle_ids)
            try:
                if len(u) != 4:
                    raise ValueError
                self._u[i] = u
            except (ValueError, TypeError):
                raise InvalidInputError(f"commands[{vid}]", f"expected 4 numbers, got {u!r}") from None
        for vid, a in armed.items():
            i = index.get(vid)
            if i is None:
                raise UnknownVehicleError(vid, self.vehicle_ids)
            self._armed[i] = bool(a)
        self._advance()

    def step_arrays(self, commands: np.ndarray, armed: np.ndarray) -> None:
        """:meth:`step` with the commands and armed flags of every vehicle as arrays (the lockstep loop's path).

        Parameters
        ----------
        commands
            ``(N, 4)`` normalised motor commands, rows in :attr:`vehicle_ids` order (a vehicle
            that sent nothing keeps its row from the last period, e.g. :meth:`commands_array`).
        armed
            ``(N,)`` armed flags, same order.
        """
        self._u[:] = commands
        self._armed[:] = armed
        self._advance()

    def _advance(self) -> None:
        if not self._update_omega_c():
            bad = [self.vehicle_ids[i] for i in np.flatnonzero(~np.isfinite(self._u).all(axis=1))]
            self._u[~np.isfinite(self._u)] = 0.0
            raise InvalidInputError(f"commands[{bad[0]}]", "not finite")
        m = self._model
        t0 = self._k * self.control_period_s
        dyn.integrate(self._y, self._omega_c, self._landed, m.params, m.g1, m.g2, m.sinusoids, self._extra,
                      t0, self.physics_step_s, self.substeps, self._traj, self._acc, self._touchdown)
        self._k += 1
        o = self._obstacles
        hits = col.sweep_contacts(self._traj, t0, self.physics_step_s, self._half_extent, o.axes, o.axis_max,
                                  o.axis_min, o.start, self._separation, self._obs_entry, self._obs_depth,
                                  self._pair_entry, self._pair_depth, self._minima)
        if hits or self._open:
            self._book_contacts(hits)
        if self._touchdown.max() > self.crash_speed_m_s:
            self._book_touchdowns(t0)
        self._delay.push(self._y)
        self._draw_noise()
        self._compose()

    def _update_omega_c(self) -> bool:
        return dyn.rotor_speed_commands(self._u, self._armed, self._w_min, self._w_span, self._omega_c)

    def _draw_noise(self) -> None:
        if self._noise_row == _NOISE_BLOCK:
            for i, rng in enumerate(self._rngs):
                rng.standard_normal(out=self._noise_block[i])
            self._noise_row = 0
        self._noise = self._noise_block[:, self._noise_row, :]
        self._noise_row += 1

    def _refresh_derivatives(self) -> None:
        m = self._model
        dyn.derivatives(self._y, self._omega_c, self._landed, m.params, m.g1, m.g2, m.sinusoids, self._extra,
                        self.time_s, self._acc)

    def _compose(self) -> None:
        sen.compose(self._y, self._acc, self._delay.delayed(), self._noise, self._biases, self._sensor_model.stds,
                    self._meas)

    def _book_contacts(self, hits: int) -> None:
        t_end = self.time_s
        if hits:
            ids = self.vehicle_ids
            names = self._obstacles.names
            for i, o in zip(*np.nonzero(~np.isnan(self._obs_entry))):
                self._note(("obstacle", int(i), int(o)), float(self._obs_entry[i, o]), float(self._obs_depth[i, o]),
                           ids[i], names[o], t_end)
            for i, j in zip(*np.nonzero(~np.isnan(self._pair_entry))):
                a, b = sorted((ids[i], ids[j]))
                self._note(("vehicle", int(i), int(j)), float(self._pair_entry[i, j]),
                           float(self._pair_depth[i, j]), a, b, t_end)
        for key in [k for k, seen in self._last_seen.items() if t_end - seen > self.collision_debounce_s + 1e-12]:
            self._open.pop(key, None)
            del self._last_seen[key]

    def _book_touchdowns(self, t0: float) -> None:
        h = self.physics_step_s
        for i in np.flatnonzero(self._touchdown > self.crash_speed_m_s):
            z = self._traj[i, :, 2]
            k = 1
            while k < z.shape[0] - 1 and not (z[k] >= 0.0 and z[k - 1] < 0.0):
                k += 1
            # The ground is crossed inside step k: interpolate with the touch-down speed.
            t_hit = t0 + (k - 1) * h + min(h, -z[k - 1] / self._touchdown[i])
            self.collisions.append(Collision(time_s=t_hit, kind="ground", a=self.vehicle_ids[i], b="ground",
                                             depth_m=0.0, end_time_s=t_hit, speed_m_s=float(self._touchdown[i])))

    def _entry_speed(self, i: int, j: int | None, entry: float) -> float:
        """Speed over the physics step of first contact (relative to vehicle row ``j`` if given)."""
        t0 = self.time_s - self.control_period_s
        k = min(self.substeps - 1, max(0, int((entry - t0) / self.physics_step_s)))
        d = self._traj[i, k + 1] - self._traj[i, k]
        if j is not None:
            d = d - (self._traj[j, k + 1] - self._traj[j, k])
        return float(np.linalg.norm(d) / self.physics_step_s)

    def _note(self, key: tuple[str, int, int], entry: float, depth: float, a: int, b: int | str,
              t_end: float) -> None:
        idx = self._open.get(key)
        if idx is None:
            self._open[key] = len(self.collisions)
            speed = self._entry_speed(key[1], key[2] if key[0] == "vehicle" else None, entry)
            self.collisions.append(Collision(time_s=entry, kind=key[0], a=a, b=b, depth_m=depth, end_time_s=t_end,
                                             speed_m_s=speed))
        else:
            old = self.collisions[idx]
            self.collisions[idx] = replace(old, depth_m=max(old.depth_m, depth), end_time_s=t_end)
        self._last_seen[key] = t_end

    # ------------------------------------------------------------------ read-out
    @property
    def open_collisions(self) -> tuple[int, ...]:
        """Indices into :attr:`collisions` of the contacts that are still open (not debounced away)."""
        return tuple(sorted(self._open.values()))

    def sensor_biases(self, vehicle_id: int) -> tuple[np.ndarray, np.ndarray]:
        """The constant accelerometer (m/s², FRD) and gyro (rad/s, FRD) biases drawn for ``vehicle_id``."""
        b = self._biases[self.index_of(vehicle_id)]
        return b[:3].copy(), b[3:].copy()

    def min_clearances(self) -> tuple[float, float]:
        """Running minima so far: obstacle gap (m, vehicle box vs polytope; negative = penetration) and
        centre-to-centre distance between two vehicles (m); ``inf`` when there is nothing to measure."""
        return float(self._minima[0]), float(self._minima[1])

    def sensors(self, vehicle_id: int) -> SensorSample:
        """What vehicle ``vehicle_id``'s sensors read at the current time (noise drawn once per instant)."""
        r = self._meas[self.index_of(vehicle_id)].copy()  # one copy; the fields are views of it
        return Measurement(time_s=self.time_s, accel_frd=r[0:3], gyro_frd=r[3:6],
                           position_ned=r[6:9], velocity_ned=r[9:12], quaternion=r[12:16],
                           rotor_speeds_rad_s=r[16:20])

    def state(self, vehicle_id: int) -> VehicleState:
        """Ground truth of vehicle ``vehicle_id`` now."""
        i = self.index_of(vehicle_id)
        y, a = self._y[i].copy(), self._acc[i].copy()  # the fields are views of these copies
        return VehicleState(vehicle_id=self.vehicle_ids[i], time_s=self.time_s, position_ned=y[0:3],
                            velocity_ned=y[3:6], quaternion=y[6:10], body_rates_frd=y[10:13],
                            rotor_speeds_rad_s=y[13:17], acceleration_ned=a[0:3],
                            angular_acceleration_frd=a[3:6], landed=bool(self._landed[i]),
                            armed=bool(self._armed[i]))

    def state_array(self) -> np.ndarray:
        """``(N, 17)`` true states (layout :mod:`simlink.dynamics`), rows in :attr:`vehicle_ids` order; read-only view."""
        v = self._y.view()
        v.flags.writeable = False
        return v

    def measurement_array(self) -> np.ndarray:
        """``(N, 20)`` sensor readings now (the rows :meth:`sensors` returns: accel, gyro, position, velocity,
        quaternion, rotor speeds; layout :data:`simlink.sensors.OUTPUT_SIZE`), rows in :attr:`vehicle_ids`
        order; read-only view, updated in place by :meth:`step`."""
        v = self._meas.view()
        v.flags.writeable = False
        return v

    def acceleration_array(self) -> np.ndarray:
        """``(N, 6)`` true v̇ (m/s², NED) and Ω̇ (rad/s², FRD) now; read-only view."""
        v = self._acc.view()
        v.flags.writeable = False
        return v

    def commands_array(self) -> np.ndarray:
        """``(N, 4)`` last normalised commands (unclipped, as received); read-only view."""
        v = self._u.view()
        v.flags.writeable = False
        return v

    def armed_array(self) -> np.ndarray:
        """``(N,)`` armed flags; read-only view."""
        v = self._armed.view()
        v.flags.writeable = False
        return v

    def landed_array(self) -> np.ndarray:
        """``(N,)`` landed flags; read-only view."""
        v = self._landed.view()
        v.flags.writeable = False
        return v

    @staticmethod
    def _vector(what: str, value: object, n: int) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise InvalidInputError(what, f"expected {n} numbers, got {value!r}") from None
        if a.shape != (n,):
            raise InvalidInputError(what, f"expected {n} numbers, got {a.size}")
        if not np.isfinite(a).all():
            raise InvalidInputError(what, f"not finite: {list(a)}")
        return a
