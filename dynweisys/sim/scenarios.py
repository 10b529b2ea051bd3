"""Scenarios for the plant: the thesis' test configurations, working cycles, calibration runs.

A :class:`Scenario` is a description, not a simulation: per hydraulic function a stroke
reference (piecewise-linear waypoints that the plant's operator model tracks), a commanded
travel speed, the payload (and how its mass/CoG change: filling, dumping, shifting), terrain,
effects and a seed. Each scenario function takes named parameters and returns one; positions are
given as *fractions of the stroke range* (0 = retracted end stop, 1 = extended) so that every
scenario works for any machine description. :data:`SCENARIOS` maps names to the functions and
:func:`simulate_main` runs one and writes the recording and its separate ground truth (the
``dynweisys simulate SCENARIO --seed N -o DIR`` command).

Thesis references: test configurations 1–5 (5.2–5.4), rough starts/stops (5.5), working
cycles (5.6.1), calibration manoeuvres (4.6.2–4.6.4: slow empty boom movements at ≈0.015 m/s
cylinder speed, several speeds, static poses; 3.5–3.6 IMU poses).
"""

from __future__ import annotations

import bisect
import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..machine import MachineSpec, read_machine_spec, reference_urdf
from .mechanics import (
    AsBuilt,
    Bump,
    Payload,
    Terrain,
    Tyres,
    bucket_load,
    known_weight,
    no_payload,
    pallet_fork,
)

__all__ = [
    "Scenario",
    "ScenarioBuilder",
    "SCENARIOS",
    "THESIS_TEST_WEIGHTS",
    "simulate_main",
    "resolve_effects",
    "list_scenarios",
    "configuration_1",
    "configuration_2",
    "configuration_3",
    "configuration_4",
    "configuration_5",
    "working_cycle",
    "lift_lower_speeds",
    "rough_start_stop",
    "tilted_machine",
    "calibration_slow_boom",
    "calibration_speeds",
    "calibration_static_poses",
    "multi_truck_job",
    "swinging_load",
    "bale_handling",
    "hold",
]

#: Known payloads of the thesis' repeatability tests (5.6, Table 5.2) [kg].
THESIS_TEST_WEIGHTS = (306.0, 1024.0, 1524.0, 1724.0)


class _PiecewiseLinear:
    """A piecewise-linear function of time, held constant outside its points, with its exact
    running integral (for the moving-average smoothing)."""

    def __init__(self, points: list[tuple[float, float]]):
        self.t = [float(p[0]) for p in points]
        self.v = [float(p[1]) for p in points]
        self.cum = [0.0]
        for i in range(1, len(self.t)):
            self.cum.append(self.cum[-1] + 0.5 * (self.v[i] + self.v[i - 1]) * (self.t[i] - self.t[i - 1]))

    def value(self, t: float) -> tuple[float, float]:
        """(value, slope) at t."""
        ts = self.t
        if t <= ts[0]:
            return self.v[0], 0.0
        if t >= ts[-1]:
            return self.v[-1], 0.0
        i = bisect.bisect_right(ts, t) - 1
        t0, t1 = ts[i], ts[i + 1]
        if t1 <= t0:
            return self.v[i + 1], 0.0
        slope = (self.v[i + 1] - self.v[i]) / (t1 - t0)
        return self.v[i] + slope * (t - t0), slope

    def integral(self, t: float) -> float:
        """∫ from t_0 to t (negative extent before t_0 at the first value)."""
        ts = self.t
        if t <= ts[0]:
            return self.v[0] * (t - ts[0])
        if t >= ts[-1]:
            return self.cum[-1] + self.v[-1] * (t - ts[-1])
        i = bisect.bisect_right(ts, t) - 1
        v, _ = self.value(t)
        return self.cum[i] + 0.5 * (self.v[i] + v) * (t - ts[i])

    def smoothed(self, t: float, width: float) -> tuple[float, float]:
        """Moving average of width ``width`` [s]: value and slope (trapezoidal speed profile with
        acceleration phases of ``width``, how an operator opens and closes a valve)."""
        if width <= 0.0:
            return self.value(t)
        h = 0.5 * width
        val = (self.integral(t + h) - self.integral(t - h)) / width
        slope = (self.value(t + h)[0] - self.value(t - h)[0]) / width
        return val, slope


def _integral(points: list[tuple[float, float]], t: float) -> float:
    """∫_{t_0}^{t} of the piecewise-linear function through ``points`` (held outside)."""
    return _PiecewiseLinear(points).integral(t)


def _smoothed(points: list[tuple[float, float]], t: float, width: float) -> tuple[float, float]:
    """Moving average of width ``width`` [s] of a piecewise-linear reference: value and slope."""
    return _PiecewiseLinear(points).smoothed(t, width)


def _interp(points: list[tuple[float, float]], t: float) -> tuple[float, float]:
    """Value and slope of a piecewise-linear function through ``points`` at ``t``."""
    ts = [p[0] for p in points]
    if t <= ts[0]:
        return points[0][1], 0.0
    if t >= ts[-1]:
        return points[-1][1], 0.0
    i = bisect.bisect_right(ts, t) - 1
    (t0, v0), (t1, v1) = points[i], points[i + 1]
    if t1 <= t0:
        return v1, 0.0
    slope = (v1 - v0) / (t1 - t0)
    return v0 + slope * (t - t0), slope


@dataclass
class Scenario:
    """A plant run described by references and schedules (see the module docstring).

    Parameters
    ----------
    name : str
        Scenario name.
    duration : float
        Simulated time [s].
    waypoints : dict[str, list[(float, float)]]
        Function → [(t [s], stroke [m])], piecewise linear, held before the first and after the
        last point.
    travel : list[(float, float)]
        [(t [s], travel speed [m/s])], piecewise linear (positive forward).
    payload : Payload
        What hangs on the tool carrier at the start.
    payload_events : list[(float, float or None, tuple or None)]
        [(t [s], load mass [kg] or None, load CoG in K4 [m] or None)]: mass and CoG are each
        interpolated linearly between the events that set them (filling, dumping, shifting).
    terrain : Terrain
        Ground.
    effects : object or None
        Plant effects (None = the plant's default).
    as_built : AsBuilt or None
        As-built perturbation (None = the plant's default).
    seed : int
        Seed (sensor noise, as-built draw).
    settle_time : float
        Closed-valve time before the recording starts [s].
    description : str
        Free text (copied into the recording's notes).
    smoothing : float
        Width of the moving average applied to the stroke references [s]: the acceleration
        phase of each move (0 = abrupt starts and stops, thesis 5.5).
    """

    name: str
    duration: float
    waypoints: dict[str, list[tuple[float, float]]]
    travel: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 0.0)])
    payload: Payload = field(default_factory=no_payload)
    payload_events: list[tuple[float, float | None, tuple | None]] = field(default_factory=list)
    terrain: Terrain = field(default_factory=Terrain)
    effects: Any = None
    as_built: AsBuilt | None = None
    seed: int = 0
    settle_time: float = 0.5
    description: str = ""
    smoothing: float = 0.4

    def initial_strokes(self) -> dict[str, float]:
        """Stroke per function at t = 0 [m]."""
        return {f: pts[0][1] for f, pts in self.waypoints.items()}

    def stroke_reference(self, function: str, t: float) -> tuple[float, float]:
        """(stroke [m], stroke rate [m/s]) the operator aims at for ``function`` at ``t`` [s]."""
        cache = self.__dict__.setdefault("_pl_cache", {})
        key = (function, id(self.waypoints[function]), len(self.waypoints[function]))
        pl = cache.get(key)
        if pl is None:
            pl = cache[key] = _PiecewiseLinear(self.waypoints[function])
        return pl.smoothed(t, self.smoothing)

    def travel_speed(self, t: float) -> float:
        """Commanded travel speed at ``t`` [m/s]."""
        return _interp(self.travel, t)[0]

    @property
    def payload_schedule(self) -> bool:
        """Whether the load changes during the run."""
        return bool(self.payload_events)

    def payload_at(self, t: float) -> tuple[float | None, np.ndarray | None]:
        """(load mass [kg], load CoG in K4 [m]) at ``t``; None where no event sets it."""
        masses = [(e[0], e[1]) for e in self.payload_events if e[1] is not None]
        cogs = [(e[0], e[2]) for e in self.payload_events if e[2] is not None]
        m = _interp(masses, t)[0] if masses else None
        c = None
        if cogs:
            c = np.array([_interp([(tt, float(cc[i])) for tt, cc in cogs], t)[0] for i in range(3)])
        return m, c


class ScenarioBuilder:
    """Write a scenario as a sequence of moves (fractions of the stroke ranges).

    Parameters
    ----------
    machine : MachineSpec
        The machine (stroke ranges, function names).
    start : dict[str, float]
        Initial position per function as a fraction of its stroke range [-].
    margin : float
        Distance kept from the end stops at fractions 0 and 1 [m] (the operator does not slam
        the cylinders into the stops).

    Examples
    --------
    >>> from dynweisys.machine import read_machine_spec, reference_urdf
    >>> b = ScenarioBuilder(read_machine_spec(reference_urdf()), {"boom": 0.2, "bucket": 0.0})
    >>> _ = b.hold(1.0).move(0.05, boom=0.8).hold(1.0)
    >>> sc = b.build("demo")
    >>> round(sc.duration, 2)
    8.6
    """

    def __init__(self, machine: MachineSpec, start: dict[str, float], margin: float = 0.015):
        self.machine = machine
        self.margin = float(margin)
        self.t = 0.0
        self.pos = {}
        self.wp: dict[str, list[tuple[float, float]]] = {}
        for f in machine.functions:
            frac = start.get(f, 0.5)
            s = self.stroke(f, frac)
            self.pos[f] = s
            self.wp[f] = [(0.0, s)]
        self.travel: list[tuple[float, float]] = [(0.0, 0.0)]
        self.events: list[tuple[float, float | None, tuple | None]] = []
        self.v = 0.0

    def stroke(self, function: str, fraction: float) -> float:
        """Stroke [m] at a fraction of the range, kept ``margin`` (15 mm) off the end stops."""
        c = self.machine.cylinders_of(function)[0]
        margin = self.margin
        frac = min(max(fraction, 0.0), 1.0)
        return c.stroke_min + margin + frac * (c.stroke_max - c.stroke_min - 2 * margin)

    def hold(self, duration: float) -> ScenarioBuilder:
        """Keep every cylinder where it is for ``duration`` [s]."""
        self.t += duration
        for f in self.wp:
            self.wp[f].append((self.t, self.pos[f]))
        return self

    def move(self, speed: float | dict[str, float], **targets: float) -> ScenarioBuilder:
        """Move functions to target fractions at a cylinder speed [m/s] (per function if dict),
        all starting together; the move lasts as long as the slowest."""
        durs = {}
        for f, frac in targets.items():
            v = speed[f] if isinstance(speed, dict) else speed
            s = self.stroke(f, frac)
            durs[f] = abs(s - self.pos[f]) / max(v, 1e-6)
        T = max(durs.values()) if durs else 0.0
        t0 = self.t
        for f, frac in targets.items():
            s = self.stroke(f, frac)
            self.wp[f].append((t0 + durs[f], s))
            self.pos[f] = s
        self.t = t0 + T
        for f in self.wp:
            if self.wp[f][-1][0] < self.t:
                self.wp[f].append((self.t, self.pos[f]))
        return self

    def drive(self, speed: float, duration: float, ramp: float = 1.0, **moves) -> ScenarioBuilder:
        """Travel at ``speed`` [m/s] for ``duration`` [s] (ramps of ``ramp`` s at both ends);
        ``moves`` = optional simultaneous cylinder moves (``boom=0.9, speed_boom=0.05``)."""
        t0 = self.t
        self.travel += [(t0, 0.0), (t0 + ramp, speed), (t0 + duration - ramp, speed), (t0 + duration, 0.0)]
        targets = {k: v for k, v in moves.items() if not k.startswith("speed_")}
        if targets:
            sp = {f: moves.get(f"speed_{f}", 0.05) for f in targets}
            self.move(sp, **targets)
            self.t = max(self.t, t0 + duration)
        else:
            self.t = t0 + duration
        for f in self.wp:
            if self.wp[f][-1][0] < self.t:
                self.wp[f].append((self.t, self.pos[f]))
        return self

    def load(self, mass: float | None = None, cog=None, duration: float = 0.0) -> ScenarioBuilder:
        """Change the load to ``mass`` [kg] / ``cog`` (K4) [m] over ``duration`` [s] (cylinders
        held); the change starts now."""
        t0 = self.t
        if not self.events:
            self.events.append((0.0, self._m0, self._c0))
        # keep the value until now, then ramp
        last_m = next((e[1] for e in reversed(self.events) if e[1] is not None), None)
        last_c = next((e[2] for e in reversed(self.events) if e[2] is not None), None)
        self.events.append((t0, last_m if mass is not None else None, last_c if cog is not None else None))
        self.events.append((t0 + max(duration, 1e-3), mass, tuple(cog) if cog is not None else None))
        return self.hold(max(duration, 1e-3))

    _m0: float | None = None
    _c0: tuple | None = None

    def with_payload(self, payload: Payload, default_cog) -> ScenarioBuilder:
        """Declare the initial payload (needed before :meth:`load`)."""
        self._m0 = payload.mass
        self._c0 = tuple(payload.cog if payload.cog is not None else default_cog)
        return self

    def build(self, name: str, **kw) -> Scenario:
        """The :class:`Scenario` (``kw``: the remaining Scenario fields)."""
        return Scenario(name=name, duration=self.t, waypoints={f: list(v) for f, v in self.wp.items()},
                        travel=list(self.travel), payload_events=list(self.events), **kw)


def _machine(urdf_path) -> MachineSpec:
    return read_machine_spec(urdf_path if urdf_path is not None else reference_urdf())


def _payload_point(machine: MachineSpec) -> tuple[float, float, float]:
    """The payload frame's position on the tool carrier (K4) [m], from the URDF."""
    import xml.etree.ElementTree as ET

    root = ET.parse(machine.urdf_path).getroot()
    for j in root.findall("joint"):
        if j.find("child").get("link") == machine.payload_frame:
            o = j.find("origin")
            return tuple(float(x) for x in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split())
    return (0.0, 0.0, 0.0)


def ground_clearance(machine: MachineSpec, builder: ScenarioBuilder, boom: float, bucket: float,
                     cog_k4, tyres: Tyres | None = None, sag: float = 0.03) -> float:
    """Height of a load's CoG above flat ground at a pose (fractions), for
    ``Payload.ground_clearance``: below this pose the load rests on the ground [m].

    Uses the estimator's kinematics (LoaderModel) only to place the scenario; ``sag`` is the
    tyres' static deflection [m], ``tyres.radius`` the axle height above ground.
    """
    from ..model import LoaderModel

    lm = LoaderModel(machine.urdf_path)
    fb, fk = machine.functions[0], machine.functions[1]
    phi_bm, phi_4 = lm.angles_from_strokes(builder.stroke(fb, boom), builder.stroke(fk, bucket))
    q = lm.solve(phi_bm, phi_4)
    lm.frame_placement(q, machine.payload_frame)  # forward kinematics: updates oMi
    oMk4 = lm.data.oMi[lm.model.getJointId(machine.j2)]
    z_cog = float((oMk4.rotation @ np.asarray(cog_k4, dtype=float) + oMk4.translation)[2])
    t = tyres or Tyres()
    z_ground = machine.vehicle.axle_z - t.radius + sag
    return z_cog - z_ground


def _b(machine, **start):
    fns = machine.functions
    st = {fns[0]: start.get("boom", 0.2), fns[1]: start.get("bucket", 0.0)}
    return ScenarioBuilder(machine, st), fns[0], fns[1]


# ============================================================================ scenarios
def hold(duration: float = 5.0, payload_mass: float = 0.0, boom: float = 0.3, bucket: float = 0.2,
         seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """The loader standing still at one pose (statics, sensor noise, settling).

    Parameters
    ----------
    duration : float
        [s].
    payload_mass : float
        Test weight [kg] (0 = empty).
    boom, bucket : float
        Pose as fractions of the stroke ranges [-].
    """
    m = _machine(urdf_path)
    b, _, _ = _b(m, boom=boom, bucket=bucket)
    b.hold(duration)
    pl = known_weight(payload_mass) if payload_mass > 0 else no_payload()
    return b.build("hold", payload=pl, seed=seed, description="loader at rest", **kw)


def configuration_1(payload_mass: float = 1024.0, speeds=(0.03, 0.06, 0.10), bucket: float = 0.0,
                         low: float = 0.1, high: float = 0.9, dwell: float = 2.0, seed: int = 0,
                         urdf_path=None, **kw) -> Scenario:
    """Test configuration 1 (thesis 5.2, fig. 5.2): lift and lower the boom with a known payload
    at different cylinder speeds, bucket cylinders held.

    Parameters
    ----------
    payload_mass : float
        Known payload on the tool carrier [kg].
    speeds : sequence of float
        Boom cylinder speeds of the successive up/down movements [m/s].
    bucket : float
        Bucket position (fraction; 0 = rollback end stop side) [-].
    low, high : float
        Boom range of the movements (fractions) [-].
    dwell : float
        Standstill between movements [s].
    """
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=low, bucket=bucket)
    b.hold(dwell)
    for v in speeds:
        b.move(v, **{fb: high}).hold(dwell).move(v, **{fb: low}).hold(dwell)
    return b.build("test_configuration_1", payload=known_weight(payload_mass), seed=seed,
                   description="TC1: boom up/down at several speeds, bucket held (5.2)", **kw)


def configuration_2(payload_mass: float = 1724.0, boom: float = 0.5, cycles: int = 2,
                         speed: float = 0.05, low: float = 0.0, high: float = 0.8, dwell: float = 2.0,
                         seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Test configuration 2 (thesis 5.3, fig. 5.5): the tool carrier with 1724 kg is moved up and
    down (the payload CoG moves relative to the boom), boom held.

    Parameters
    ----------
    payload_mass : float
        [kg].
    boom : float
        Boom position (fraction) [-].
    cycles : int
        Number of bucket up/down cycles.
    speed : float
        Bucket cylinder speed [m/s].
    low, high : float
        Bucket range (fractions) [-].
    """
    m = _machine(urdf_path)
    b, _, fk = _b(m, boom=boom, bucket=low)
    b.hold(dwell)
    for _ in range(cycles):
        b.move(speed, **{fk: high}).hold(dwell).move(speed, **{fk: low}).hold(dwell)
    return b.build("test_configuration_2", payload=known_weight(payload_mass), seed=seed,
                   description="TC2: tool carrier up/down with a payload, boom held (5.3)", **kw)


def configuration_3(load_mass: float = 65.0, fork_mass: float = 242.0, positions: int = 5,
                         x_first: float = 0.6, x_last: float = 4.4, dwell: float = 5.0,
                         shift_time: float = 3.0, boom: float = 0.3, bucket: float = 0.25,
                         seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Test configuration 3 (thesis 5.3, fig. 5.7): a long pallet fork (242 kg) with a 65 kg load
    shifted to five positions over ≈4 m; the loader does not move.

    Parameters
    ----------
    load_mass, fork_mass : float
        [kg].
    positions : int
        Number of load positions.
    x_first, x_last : float
        First and last load position along the fork, x in K4 [m].
    dwell : float
        Time at each position [s].
    shift_time : float
        Time to slide the load to the next position [s].
    boom, bucket : float
        Pose (fractions) [-].
    """
    m = _machine(urdf_path)
    b, _, _ = _b(m, boom=boom, bucket=bucket)
    pl = pallet_fork(load_mass, x_first, fork_mass)
    b.with_payload(pl, pl.cog)
    b.hold(dwell)
    for x in np.linspace(x_first, x_last, positions)[1:]:
        b.load(cog=(float(x), 0.0, pl.cog[2]), duration=shift_time).hold(dwell)
    return b.build("test_configuration_3", payload=pl, seed=seed,
                   description="TC3: pallet fork, load shifted along the tines, loader still (5.3)", **kw)


def configuration_4(speeds=(0.02, 0.05, 0.08, 0.11), bucket: float = 0.1, low: float = 0.1,
                         high: float = 0.9, dwell: float = 2.0, seed: int = 0, urdf_path=None,
                         **kw) -> Scenario:
    """Test configuration 4 (thesis 5.4, fig. 5.9): no tool or payload; boom up and down at
    different cylinder speeds, bucket held (friction grows with speed through the return
    pressure)."""
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=low, bucket=bucket)
    b.hold(dwell)
    for v in speeds:
        b.move(v, **{fb: high}).hold(dwell).move(v, **{fb: low}).hold(dwell)
    return b.build("test_configuration_4", payload=no_payload(), seed=seed,
                   description="TC4: empty loader, boom up/down at several speeds (5.4)", **kw)


def configuration_5(payload_mass: float = 1024.0, speed: float = 0.06, cycles: int = 2,
                         dwell: float = 1.5, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Test configuration 5 (thesis 5.4, fig. 5.10): 1024 kg, movements of boom and bucket
    cylinders (alone and together)."""
    m = _machine(urdf_path)
    b, fb, fk = _b(m, boom=0.1, bucket=0.0)
    b.hold(dwell)
    for _ in range(cycles):
        b.move(speed, **{fb: 0.7}).hold(dwell)
        b.move(speed, **{fk: 0.5}).hold(dwell)
        b.move(speed, **{fb: 0.3, fk: 0.1}).hold(dwell)
        b.move(speed, **{fb: 0.9, fk: 0.4}).hold(dwell)
        b.move(speed, **{fb: 0.1, fk: 0.0}).hold(dwell)
    return b.build("test_configuration_5", payload=known_weight(payload_mass), seed=seed,
                   description="TC5: 1024 kg, boom and bucket movements (5.4)", **kw)


def working_cycle(payload_mass: float = 1524.0, travel_speed: float = 1.5, travel_time: float = 8.0,
                  lift_speed: float = 0.06, dump_speed: float = 0.08, dump_load: bool = False,
                  cycles: int = 1, bumps: bool = True, on_ground: bool = True, touch: float = 0.06,
                  seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """A loading cycle (thesis 5.6.1): set the payload down, lift it off the ground, travel
    forward while raising the boom fully, dump (bucket cylinders out), bucket back, travel
    back; finally set it down again.

    Parameters
    ----------
    payload_mass : float
        Known payload permanently on the tool carrier [kg] (the thesis' test weights), or the
        bucket load when ``dump_load``.
    travel_speed : float
        [m/s].
    travel_time : float
        Duration of each travel leg [s].
    lift_speed, dump_speed : float
        Cylinder speeds [m/s].
    dump_load : bool
        The load leaves the bucket while dumping (mass → 0) and is back at the next cycle start.
    cycles : int
        Number of cycles.
    bumps : bool
        Put a few 3–6 cm bumps on the travel path.
    on_ground : bool
        The load rests on the ground below the boom position ``touch`` (fraction) and is lifted
        off it (truth: ``load_ground_force``, ``payload_supported``).
    touch : float
        Boom fraction at which the load touches the ground [-].
    """
    m = _machine(urdf_path)
    b, fb, fk = _b(m, boom=0.12, bucket=0.0)
    ppt = _payload_point(m)
    pl = bucket_load(1.0, payload_mass) if dump_load else known_weight(payload_mass)
    if on_ground:
        clearance = ground_clearance(m, b, touch, 0.0, pl.cog if pl.cog is not None else ppt)
        pl = replace(pl, ground_clearance=clearance, ground_stiffness=2.0e5, ground_damping=2.0e4)
    b.with_payload(pl, ppt)
    b.hold(1.0)
    low = max(touch - 0.02, 0.0) if on_ground else 0.05
    for i in range(cycles):
        b.move(lift_speed, **{fb: low}).hold(1.5)  # set down: the load rests on the ground
        if dump_load and i > 0:
            b.load(mass=payload_mass, duration=2.0)  # fill at the pile
        b.move(lift_speed, **{fb: 0.25}).hold(0.5)  # lift off the ground
        b.drive(travel_speed, travel_time, **{fb: 0.95, f"speed_{fb}": lift_speed})
        b.hold(1.0)
        b.move(dump_speed, **{fk: 0.9})
        if dump_load:
            b.load(mass=0.0, duration=1.5)
        b.hold(0.5).move(dump_speed, **{fk: 0.0}).hold(0.5)
        b.drive(-travel_speed, travel_time, **{fb: 0.25, f"speed_{fb}": lift_speed})
    b.move(lift_speed, **{fb: low}).hold(1.5)
    terrain = Terrain()
    if bumps:
        d = travel_speed * travel_time
        terrain = Terrain(bumps=(Bump(0.3 * d, 0.95, 0.04, 0.6), Bump(0.55 * d, -0.95, 0.06, 0.8),
                                 Bump(0.8 * d, 0.0, 0.03, 2.5)))
    return b.build("working_cycle", payload=pl, terrain=terrain, seed=seed,
                   description="working cycle: lift, travel+raise, dump, return, lower (5.6.1)", **kw)


def diagnosis_protocol(payload_mass: float = 0.0, speeds=(0.03, 0.08), buckets=(0.15, 0.75), low: float = 0.15,
                       high: float = 0.9, travel_speed: float = 1.5, travel_time: float = 3.0, seed: int = 0,
                       urdf_path=None, **kw) -> Scenario:
    """A manoeuvre for the gap diagnosis (issue #9) with a known test weight held throughout.

    Boom sweeps over most of its range at two speeds with the bucket at two angles (the pose
    variety that tells the gravity-lever signatures apart: an extra boom mass acts at J1 only,
    an IMU scale error with the whole model torque, a pressure-sensor gain with the measured one),
    a bucket sweep at mid boom, and a short drive forward and back over bumps with the boom
    raised and lowered on the way (accelerations of the chassis: IMU and time-lag signatures).

    Parameters
    ----------
    payload_mass : float
        Test weight on the tool carrier [kg] (0 = empty); it never touches the ground.
    speeds : sequence of float
        Boom cylinder speeds of the sweeps [m/s].
    buckets : sequence of float
        Bucket poses of the sweeps (fractions of its stroke range).
    low, high : float
        Boom range of the sweeps (fractions).
    """
    m = _machine(urdf_path)
    b, fb, fk = _b(m, boom=low, bucket=buckets[0])
    pl = known_weight(payload_mass) if payload_mass > 0 else no_payload()
    b.with_payload(pl, _payload_point(m))
    b.hold(1.5)
    for k in buckets:
        b.move(0.06, **{fk: k}).hold(1.0)
        for v in speeds:
            b.move(v, **{fb: high}).hold(1.5).move(v, **{fb: low}).hold(1.5)
    b.move(0.06, **{fb: 0.5}).hold(1.0)
    b.move(0.06, **{fk: buckets[-1]}).hold(1.0).move(0.06, **{fk: buckets[0]}).hold(1.0)
    b.drive(travel_speed, travel_time, **{fb: high, f"speed_{fb}": 0.06}).hold(1.0)
    b.drive(-travel_speed, travel_time, **{fb: low, f"speed_{fb}": 0.06}).hold(1.5)
    d = travel_speed * travel_time
    terrain = Terrain(bumps=(Bump(0.4 * d, 0.95, 0.04, 0.6), Bump(0.75 * d, -0.95, 0.05, 0.8)))
    return b.build("diagnosis_protocol", payload=pl, terrain=terrain, seed=seed,
                   description="gap diagnosis: boom sweeps at two speeds and two bucket poses, a bucket "
                               "sweep, a drive over bumps; known test weight", **kw)


def lift_lower_speeds(payload_mass: float = 1024.0, speeds=(0.02, 0.04, 0.07, 0.10), bucket: float = 0.2,
                      dwell: float = 1.5, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Boom lifting and lowering cycles at several speeds with a known payload (5.6.2)."""
    sc = configuration_1(payload_mass, speeds, bucket, 0.05, 0.95, dwell, seed, urdf_path, **kw)
    sc.name = "lift_lower_speeds"
    sc.description = "boom lift/lower cycles at several speeds (5.6.2)"
    return sc


def rough_start_stop(payload_mass: float = 1724.0, speed: float = 0.11, moves: int = 4,
                     dwell: float = 1.0, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Rough operation (thesis 5.5, fig. 5.11): boom movements started and stopped abruptly at
    full speed to excite machine oscillations, after a standstill phase."""
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=0.2, bucket=0.1)
    b.hold(2.0)
    for i in range(moves):
        b.move(speed, **{fb: 0.75 if i % 2 == 0 else 0.25}).hold(dwell)
    kw.setdefault("smoothing", 0.0)
    return b.build("rough_start_stop", payload=known_weight(payload_mass), seed=seed,
                   description="abrupt boom starts/stops (5.5)", **kw)


def tilted_machine(payload_mass: float = 1024.0, slope_x_deg: float = 8.0, slope_y_deg: float = 4.0,
                   speed: float = 0.05, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Lifting and lowering on a slope (the machine pitched and rolled; A.5)."""
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=0.1, bucket=0.1)
    b.hold(2.0).move(speed, **{fb: 0.9}).hold(2.0).move(speed, **{fb: 0.1}).hold(2.0)
    terrain = Terrain(slope_x=math.radians(slope_x_deg), slope_y=math.radians(slope_y_deg))
    return b.build("tilted_machine", payload=known_weight(payload_mass), terrain=terrain, seed=seed,
                   description=f"slope {slope_x_deg}° pitch, {slope_y_deg}° roll", **kw)


def calibration_slow_boom(speed: float = 0.015, bucket: float = 0.1, low: float = 0.03, high: float = 0.97,
                          cycles: int = 1, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """Calibration: the empty boom slowly up and down at ≈0.015 m/s cylinder speed (4.6.2–4.6.4:
    quasi-static, so that the pressures give the loader's own torques plus friction)."""
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=low, bucket=bucket)
    b.hold(2.0)
    for _ in range(cycles):
        b.move(speed, **{fb: high}).hold(2.0).move(speed, **{fb: low}).hold(2.0)
    return b.build("calibration_slow_boom", payload=no_payload(), seed=seed,
                   description="calibration: empty boom slow up/down", **kw)


def calibration_speeds(speeds=(0.015, 0.03, 0.06, 0.10), bucket: float = 0.1, seed: int = 0,
                       urdf_path=None, **kw) -> Scenario:
    """Calibration: empty boom up/down at several speeds (friction vs speed, 4.1.2.2)."""
    sc = configuration_4(speeds, bucket, 0.05, 0.95, 1.5, seed, urdf_path, **kw)
    sc.name = "calibration_speeds"
    sc.description = "calibration: empty boom up/down at several speeds"
    return sc


def calibration_static_poses(poses=((0.05, 0.0), (0.35, 0.2), (0.65, 0.5), (0.95, 0.9), (0.5, 0.0)),
                             dwell: float = 4.0, speed: float = 0.06, seed: int = 0, urdf_path=None,
                             **kw) -> Scenario:
    """Calibration: the empty loader standing still at several (boom, bucket) poses (IMU mounting
    angles and biases, 3.5–3.6)."""
    m = _machine(urdf_path)
    fb, fk = m.functions[0], m.functions[1]
    b = ScenarioBuilder(m, {fb: poses[0][0], fk: poses[0][1]})
    b.hold(dwell)
    for pb, pk in poses[1:]:
        b.move(speed, **{fb: pb, fk: pk}).hold(dwell)
    return b.build("calibration_static_poses", payload=no_payload(), seed=seed,
                   description="calibration: static poses of the empty loader", **kw)


def multi_truck_job(trucks: int = 2, cycles_per_truck: int = 3, bucket_capacity: float = 1200.0,
                    fill_mean: float = 0.85, fill_spread: float = 0.15, travel_time: float = 6.0,
                    seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """A loading job: several trucks, each loaded with a few bucket cycles of varying fill.

    The bucket is filled at the pile (the load mass ramps up while the bucket is low and rolled
    back), carried, and dumped into the truck (mass → 0). Fills are drawn from a seeded
    generator: N(fill_mean, fill_spread) clipped to 0.2 … 1.2.
    """
    m = _machine(urdf_path)
    rng = np.random.default_rng(seed)
    b, fb, fk = _b(m, boom=0.02, bucket=0.0)
    ppt = _payload_point(m)
    pl = bucket_load(0.0, bucket_capacity)
    b.with_payload(pl, ppt)
    b.hold(1.0)
    for _ in range(trucks):
        for _ in range(cycles_per_truck):
            fill = float(np.clip(rng.normal(fill_mean, fill_spread), 0.2, 1.2))
            b.load(mass=fill * bucket_capacity, duration=2.0)
            b.move(0.06, **{fb: 0.25}).hold(0.3)
            b.drive(1.2, travel_time, **{fb: 0.95, f"speed_{fb}": 0.07})
            b.move(0.09, **{fk: 0.9})
            b.load(mass=0.0, duration=1.2)
            b.move(0.09, **{fk: 0.0})
            b.drive(-1.2, travel_time, **{fb: 0.02, f"speed_{fb}": 0.07})
            b.hold(0.5)
        b.hold(3.0)  # next truck arrives
    return b.build("multi_truck_job", payload=pl, seed=seed,
                   description=f"{trucks} trucks x {cycles_per_truck} bucket cycles", **kw)


def swinging_load(payload_mass: float = 800.0, rope_length: float = 0.8, speed: float = 0.09,
                  seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """A load hanging from a hinge on the tool carrier (swings after boom starts/stops)."""
    m = _machine(urdf_path)
    b, fb, _ = _b(m, boom=0.2, bucket=0.2)
    b.hold(1.5).move(speed, **{fb: 0.7}).hold(3.0).move(speed, **{fb: 0.3}).hold(3.0)
    pl = Payload("swinging_load", payload_mass, _payload_point(m), (10.0, 10.0, 10.0), swing_length=rope_length)
    return b.build("swinging_load", payload=pl, seed=seed, description="swinging payload", **kw)


def bale_handling(bale_mass: float = 350.0, clamp_mass: float = 280.0, travel_speed: float = 1.2,
                  travel_time: float = 6.0, seed: int = 0, urdf_path=None, **kw) -> Scenario:
    """A round bale in a bale clamp (a tool with its load far ahead of the carrier): lift, travel,
    stack high, travel back, lower. The clamp is tool mass (reported as ``tool_mass``)."""
    from .mechanics import bale_clamp

    m = _machine(urdf_path)
    b, fb, fk = _b(m, boom=0.1, bucket=0.1)
    pl = bale_clamp(bale_mass, clamp_mass)
    b.hold(1.5).move(0.06, **{fb: 0.3}).hold(0.5)
    b.drive(travel_speed, travel_time, **{fb: 0.9, f"speed_{fb}": 0.06, fk: 0.2, f"speed_{fk}": 0.03})
    b.hold(1.0).move(0.05, **{fk: 0.35}).hold(1.0).move(0.05, **{fk: 0.2})
    b.drive(-travel_speed, travel_time, **{fb: 0.1, f"speed_{fb}": 0.06})
    b.hold(1.5)
    return b.build("bale_handling", payload=pl, seed=seed, description="bale clamp: lift, travel, stack", **kw)


SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "hold": hold,
    "test_configuration_1": configuration_1,
    "test_configuration_2": configuration_2,
    "test_configuration_3": configuration_3,
    "test_configuration_4": configuration_4,
    "test_configuration_5": configuration_5,
    "working_cycle": working_cycle,
    "lift_lower_speeds": lift_lower_speeds,
    "rough_start_stop": rough_start_stop,
    "tilted_machine": tilted_machine,
    "calibration_slow_boom": calibration_slow_boom,
    "calibration_speeds": calibration_speeds,
    "calibration_static_poses": calibration_static_poses,
    "multi_truck_job": multi_truck_job,
    "swinging_load": swinging_load,
    "bale_handling": bale_handling,
    "diagnosis_protocol": diagnosis_protocol,
}
"""Scenario name → function (keyword arguments: the function's parameters, plus ``seed``)."""


def list_scenarios() -> dict[str, str]:
    """Scenario name → first line of its description (for ``dynweisys simulate --help``).

    Examples
    --------
    >>> "working_cycle" in list_scenarios()
    True
    """
    return {name: (fn.__doc__ or "").strip().split("\n")[0] for name, fn in SCENARIOS.items()}


def resolve_effects(effects):
    """A :class:`~dynweisys.sim.effects.PlantEffects` from an object or a string.

    Strings: ``"none"`` (all off), ``"realistic"`` (all on at default magnitudes) or a
    comma-separated list of effect names to switch on (``"seal_friction,line_pressure_drop"``).
    """
    from .effects import PlantEffects

    if effects is None or not isinstance(effects, str):
        return effects
    key = effects.strip()
    if key in ("", "none", "off"):
        return PlantEffects()
    if key == "realistic":
        return PlantEffects.realistic()
    return PlantEffects().enable(*[n.strip() for n in key.split(",") if n.strip()])


def simulate_main(scenario_name: str, seed: int = 0, out_dir: str | Path = ".", urdf_path=None,
                  effects=None, as_built: AsBuilt | None = None, progress: bool | None = None,
                  **kw) -> dict[str, Any]:
    """Run a named scenario and write ``DIR/NAME.csv|json`` and ``DIR/NAME.truth.csv|json``.

    Parameters
    ----------
    scenario_name : str
        A key of :data:`SCENARIOS`.
    seed : int
        Seed of the scenario, the as-built draw and the sensor noise.
    out_dir : str or Path
        Output directory (created).
    urdf_path : str or Path, optional
        Machine description (default: the reference loader).
    effects : PlantEffects, str or None
        Effects object or a string for :func:`resolve_effects` (``"none"``, ``"realistic"``,
        ``"seal_friction,imu_bias"``); None = the scenario's (default: all off).
    as_built : AsBuilt, optional
        Perturbation (default: the plant's).
    **kw
        Parameters of the scenario function.

    Returns
    -------
    dict
        ``recording``, ``truth`` (file paths), ``wall_time`` [s], ``simulated`` [s].
    """
    from ..recording import save_ground_truth, save_recording
    from .plant import Plant

    if scenario_name not in SCENARIOS:
        raise KeyError(f"unknown scenario {scenario_name!r}; known: {sorted(SCENARIOS)}")
    sc = SCENARIOS[scenario_name](seed=seed, urdf_path=urdf_path, **kw)
    eff = resolve_effects(effects) if effects is not None else sc.effects
    plant = Plant(urdf_path, effects=eff, as_built=as_built or sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=seed)
    t0 = _time.perf_counter()
    rec, truth = plant.run(sc, progress=progress)
    wall = _time.perf_counter() - t0
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = out / f"{scenario_name}_seed{seed}"
    rp, _ = save_recording(rec, base)
    tp, _ = save_ground_truth(truth, base)
    return {"recording": rp, "truth": tp, "wall_time": wall, "simulated": sc.duration}
