"""The plant: "the real loader" — MuJoCo mechanics + hydraulics + friction + sensors.

:class:`Plant` couples

- the closed-chain multibody model on tyres (:mod:`dynweisys.sim.mechanics`, MuJoCo),
- one :class:`~dynweisys.sim.hydraulics.HydraulicFunction` per hydraulic function (valve,
  lines, chamber pressures); its cylinder forces drive the prismatic stroke joints,
- seal friction (LuGre, :mod:`dynweisys.sim.friction`) on the strokes and bearing friction on
  the revolute joints and closure pins,
- sensors: pressures at the sensor taps (line drop) and MuJoCo's accelerometers/gyros at the
  IMU sites, passed through the sensor models, with the CAN time lag of the IMUs against the
  analog pressure sensors (thesis 2.5),

and writes a :class:`~dynweisys.recording.Recording` (what a data logger would give) and a
separate :class:`~dynweisys.recording.GroundTruth`.

Time stepping (one mechanics step ``dt`` ≈ 1 ms)::

    mj_step1                      kinematics at t
    friction(t), F_cyl = p(t)·A − F_fr   → qfrc_applied;  tyres → xfrc_applied
    mj_step2                      accelerations at t, sensors at t, integrate to t + dt
    hydraulics(t → t + dt) with the new stroke velocities (symplectic coupling)

The only use of the estimator's :class:`~dynweisys.model.LoaderModel` is to find the branch of
the closed chains for the initial assembly (``reset``); the MuJoCo model then closes its own
loops, and the initial pressures come from MuJoCo's own statics, so the plant starts at rest.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..machine import MachineSpec, read_machine_spec, reference_urdf
from ..recording import GroundTruth, Recording
from .friction import BearingFriction, BearingFrictionParams, SealFriction, SealFrictionParams
from .hydraulics import HydraulicFunction, HydraulicFunctionParams, LineParams, ValveParams
from .mechanics import AsBuilt, Mechanics, Payload, Terrain, Tyres, build_mechanics

__all__ = ["Plant", "StrokeController", "PlantEffectsLocal", "effects_summary"]

_IMU_AXES = ("ax", "ay", "az", "gx", "gy", "gz")


# ============================================================================ effects
@dataclass(frozen=True)
class PlantEffectsLocal:
    """Plant effect switches used until :mod:`dynweisys.sim.effects` provides ``PlantEffects``.

    Every field is "off" by default except where noted; see the module of the effects registry
    for the authoritative list. SI units.

    Parameters
    ----------
    seal_friction : SealFrictionParams or None
        LuGre seal friction on every cylinder (None = off).
    bearing_friction : BearingFrictionParams or None
        Bearing friction at every revolute joint and closure pin (None = off).
    sensor_line_length : float
        Line length between pressure sensor and cylinder port [m] (line pressure drop; 0 = off).
    imu_lag : float
        Delay of the IMU signals (CAN) against the pressures [s].
    imu_bias : float
        Accelerometer bias, drawn per IMU and axis as N(0, imu_bias) [m/s²].
    imu_scale : float
        Accelerometer scale error, drawn per IMU and axis as 1 + N(0, imu_scale) [-].
    imu_misalignment : float
        Mounting misalignment about y, drawn per IMU as N(0, σ) [rad].
    imu_noise : float
        White noise on the accelerometers [m/s²] (gyros: imu_noise / 10 [rad/s]).
    pressure_noise : float
        White noise on the pressure sensors [Pa].
    valve_leakage : float
        Spool-clearance leakage conductance [m³/(s Pa)] (standstill settling, A.6).
    oil_temperature : float
        Oil temperature [K].
    """

    seal_friction: SealFrictionParams | None = None
    bearing_friction: BearingFrictionParams | None = None
    sensor_line_length: float = 0.0
    imu_lag: float = 0.0
    imu_bias: float = 0.0
    imu_scale: float = 0.0
    imu_misalignment: float = 0.0
    imu_noise: float = 0.0
    pressure_noise: float = 0.0
    valve_leakage: float = 0.0
    oil_temperature: float = 323.15

    @classmethod
    def none(cls) -> PlantEffectsLocal:
        """Every effect off (an ideal plant)."""
        return cls()

    @classmethod
    def realistic(cls) -> PlantEffectsLocal:
        """Thesis-like magnitudes: eq. 4.10 friction, A.9 bearings, 1 m sensor line, 20 ms
        IMU lag, IMU errors of a few percent (thesis 2.5: ≈4 % at standstill)."""
        return cls(seal_friction=SealFrictionParams(), bearing_friction=BearingFrictionParams(),
                   sensor_line_length=1.0, imu_lag=0.02, imu_bias=0.05, imu_scale=0.01,
                   imu_misalignment=math.radians(0.5), imu_noise=0.05, pressure_noise=0.3e5,
                   valve_leakage=2e-15)


def _get(effects: Any, name: str, default):
    """An effect parameter by name (tolerant of the effects object's exact type)."""
    if effects is None:
        return default
    if isinstance(effects, dict):
        return effects.get(name, default)
    return getattr(effects, name, default)


def effects_summary(effects: Any) -> dict:
    """A JSON-serialisable description of the effects object (for the ground-truth meta)."""
    if effects is None:
        return {}
    if hasattr(effects, "to_dict"):
        try:
            return effects.to_dict()
        except Exception:  # noqa: BLE001 - best effort description only
            pass
    if is_dataclass(effects):
        out = {}
        for f in fields(effects):
            v = getattr(effects, f.name)
            out[f.name] = effects_summary(v) if is_dataclass(v) else (v if isinstance(v, (int, float, str, bool, type(None))) else repr(v))
        return out
    if isinstance(effects, dict):
        return {k: (v if isinstance(v, (int, float, str, bool, type(None))) else repr(v)) for k, v in effects.items()}
    return {"repr": repr(effects)}


def _default_effects():
    try:  # the effects registry's config class, once it exists
        from .effects import PlantEffects  # type: ignore

        return PlantEffects()
    except ImportError:
        return PlantEffectsLocal()


# ============================================================================ controller
@dataclass
class StrokeController:
    """Operator/valve model: track a stroke reference with feed-forward + P control.

    ``u = clip(ṡ_ref / v_full + k_p (s_ref − s), −1, 1)``, a spool command per function.

    Parameters
    ----------
    v_full : dict[str, float]
        Stroke speed at full valve opening per function [m/s] (from pump flow / piston area).
    kp : float
        Proportional gain [1/m] (1/kp is the error that opens the valve fully).
    deadband_comp : float
        Added command in the direction of motion to bridge the valve's spool overlap [-].
    """

    v_full: dict[str, float]
    kp: float = 30.0
    deadband_comp: float = 0.05
    hold_tolerance: float = 5e-4

    def command(self, function: str, s_ref: float, v_ref: float, s: float) -> float:
        """Valve command u ∈ [−1, 1] for one function (stroke s, reference s_ref [m], ṡ_ref [m/s])."""
        e = s_ref - s
        if v_ref == 0.0 and abs(e) < self.hold_tolerance:
            return 0.0
        u = v_ref / self.v_full[function] + self.kp * e
        if u != 0.0:
            u += math.copysign(self.deadband_comp, u)
        return min(max(u, -1.0), 1.0)


# ============================================================================ the plant
class Plant:
    """The simulated loader (see the module docstring).

    Parameters
    ----------
    urdf_path : str or Path, optional
        Machine description (default: the bundled reference loader).
    effects : PlantEffects, optional
        Effect switches (default: the effects registry's default, else all off).
    as_built : AsBuilt, optional
        Perturbation of the built machine (default :class:`AsBuilt` with ±3 % / ±20 mm).
    payload : Payload, optional
        Payload on the tool carrier (default none).
    terrain : Terrain, optional
        Ground (default flat).
    tyres : Tyres, optional
        Tyre parameters.
    seed : int
        Seeds the as-built draw and all sensor noise.
    timestep : float
        Mechanics step [s].
    output_rate : float
        Recording sample rate [Hz] (100 Hz like the thesis' CAN bus).
    rest_pressure : float
        Pressure of the unloaded chamber at rest [Pa] (trapped oil behind a closed valve).
    hydraulics : dict, optional
        Overrides for :meth:`HydraulicFunctionParams.from_cylinders` (``oil=…``, ``supply=…``,
        ``valve=…``, ``line=…``), applied to every function.

    Examples
    --------
    >>> from dynweisys.sim.mechanics import known_weight
    >>> p = Plant(payload=known_weight(1024), as_built=AsBuilt.nominal(), seed=1)
    >>> p.reset(phi_bm=-0.2, phi_4=0.1)
    >>> for _ in range(100):
    ...     p.step({"boom": 0.0, "bucket": 0.0})
    >>> bool(abs(p.mech.phi_bm + 0.2) < 1e-3)
    True
    """

    def __init__(self, urdf_path: str | Path | None = None, effects=None, as_built: AsBuilt | None = None,
                 payload: Payload | None = None, terrain: Terrain | None = None, tyres: Tyres | None = None,
                 seed: int = 0, timestep: float = 1e-3, output_rate: float = 100.0,
                 rest_pressure: float = 5.0e5, hydraulics: dict | None = None):
        self.urdf_path = Path(urdf_path) if urdf_path is not None else reference_urdf()
        self.machine: MachineSpec = read_machine_spec(self.urdf_path)
        self.effects = _default_effects() if effects is None else effects
        self.as_built = AsBuilt() if as_built is None else as_built
        self.seed = int(seed)
        self.timestep = float(timestep)
        self.output_rate = float(output_rate)
        self.rest_pressure = float(rest_pressure)
        self.mech: Mechanics = build_mechanics(self.machine, self.as_built, payload, terrain, tyres,
                                               timestep=timestep, seed=seed)
        self.rng = np.random.default_rng([self.seed, 7])
        # ---- hydraulics per function
        hyd_over = dict(hydraulics or {})
        line = hyd_over.pop("line", LineParams())
        valve = hyd_over.pop("valve", ValveParams())
        line = LineParams(**{**_asdict(line), "sensor_line_length": float(_get(self.effects, "sensor_line_length", line.sensor_line_length))})
        valve = ValveParams(**{**_asdict(valve), "leakage_conductance": float(_get(self.effects, "valve_leakage", valve.leakage_conductance))})
        self.functions = self.machine.functions
        self.hyd = {
            f: HydraulicFunction(HydraulicFunctionParams.from_cylinders(self.machine.cylinders_of(f), line=line,
                                                                       valve=valve, **hyd_over))
            for f in self.functions
        }
        self._fn_cyl = {f: [i for i, c in enumerate(self.machine.cylinders) if c.function == f] for f in self.functions}
        # ---- friction
        sp = _get(self.effects, "seal_friction", None)
        self.seal = {f: SealFriction.from_cylinders(self.machine.cylinders_of(f), sp) for f in self.functions} if sp else {}
        bp = _get(self.effects, "bearing_friction", None)
        self.bearing = BearingFriction(bp) if bp else None
        m = self.mech.model
        self._rev_joints = [n for n in self.mech.loader_joints if m.jnt_type[m.joint(n).id] == mujoco.mjtJoint.mjJNT_HINGE]
        self._rev_vadr = np.array([self.mech.vadr[n] for n in self._rev_joints])
        self._rev_child = np.array([m.jnt_bodyid[m.joint(n).id] for n in self._rev_joints])
        # ---- controller
        v_full = {}
        for f in self.functions:
            P = self.hyd[f].params
            v_full[f] = P.supply.pump_flow / float(P.area_a.sum())
        self.controller = StrokeController(v_full)
        # ---- IMU errors (drawn once per plant: a property of the installed sensors)
        self.imu_errors = self._draw_imu_errors()
        self.time = 0.0
        self._k = 0
        self.hyd_state: dict = {}
        self.fric_state: dict = {}

    # ------------------------------------------------------------------ set-up
    def _draw_imu_errors(self) -> dict:
        rng = np.random.default_rng([self.seed, 11])
        out = {}
        for s in self.machine.imus:
            out[s.name] = {
                "bias": rng.normal(0.0, float(_get(self.effects, "imu_bias", 0.0)), 3),
                "scale": 1.0 + rng.normal(0.0, float(_get(self.effects, "imu_scale", 0.0)), 3),
                "misalignment": float(rng.normal(0.0, float(_get(self.effects, "imu_misalignment", 0.0)))),
            }
        return out

    def reset(self, phi_bm: float | None = None, phi_4: float | None = None, strokes: dict | None = None,
              position: tuple[float, float] = (0.0, 0.0), settle_time: float = 0.0) -> None:
        """Assemble the machine at a pose and put it at rest.

        Parameters
        ----------
        phi_bm, phi_4 : float, optional
            Boom and tool-carrier angles [rad]. Alternatively ``strokes``.
        strokes : dict, optional
            Function → stroke [m] (e.g. ``{"boom": 1.2, "bucket": 1.4}``).
        position : (float, float)
            Chassis (x, y) in the world [m].
        settle_time : float
            Simulate this long with closed valves before returning (lets the bristles and
            tyres settle) [s].
        """
        from ..model import LoaderModel

        mech = self.mech
        m, d = mech.model, mech.data
        mujoco.mj_resetData(m, d)
        lm = LoaderModel(self.urdf_path)
        if strokes is not None:
            phi_bm, phi_4 = lm.angles_from_strokes(strokes[self.functions[0]], strokes[self.functions[1]])
        if phi_bm is None or phi_4 is None:
            raise ValueError("reset needs (phi_bm, phi_4) or strokes")
        q = lm.solve(float(phi_bm), float(phi_4))
        guess = {lm.model.names[i]: float(q[lm.model.joints[i].idx_q]) for i in range(1, lm.model.njoints)}
        if not mech.fixed_base:
            d.qpos[mech.free_qadr:mech.free_qadr + 3] = [position[0], position[1], 0.0]
            d.qpos[mech.free_qadr + 3:mech.free_qadr + 7] = [1.0, 0.0, 0.0, 0.0]
        err = mech.assemble({self.machine.j1: float(phi_bm), self.machine.j2: float(phi_4)}, guess)
        if err > 1e-9:
            raise RuntimeError(f"MuJoCo model does not assemble at ({phi_bm}, {phi_4}): closure error {err:.3g} m")
        if mech.swing_joint:
            self._hang_swing_load()
        mech.settle_chassis()
        forces = mech.static_cylinder_forces()
        strokes_now = mech.strokes()
        temp = float(_get(self.effects, "oil_temperature", 323.15))
        self.hyd_state = {}
        for f in self.functions:
            P = self.hyd[f].params
            F = forces[f]
            pa, pb = self._rest_pressures(F, float(P.area_a.sum()), float(P.area_b.sum()))
            self.hyd_state[f] = self.hyd[f].initial_state(strokes_now[self._fn_cyl[f]], p_a=pa, p_b=pb,
                                                          temperature=temp)
        self.fric_state = {f: self.seal[f].initial_state() for f in self.seal}
        self.bear_state = self.bearing.initial_state(len(self._rev_joints) + len(mech.closure_sites)) if self.bearing else None
        self.time = 0.0
        self._k = 0
        self.travel_speed = 0.0
        self._last = {"friction": np.zeros(len(self.machine.cylinders)), "force": np.zeros(len(self.machine.cylinders))}
        mujoco.mj_forward(m, d)
        self._imu_fifo: deque = deque()
        self._init_imu_fifo()
        if settle_time > 0:
            for _ in range(int(round(settle_time / self.timestep))):
                self.step({f: 0.0 for f in self.functions})
            self.time = 0.0
            self._k = 0

    def _rest_pressures(self, force: float, area_a: float, area_b: float) -> tuple[float, float]:
        """(p_A, p_B) [Pa] that give ``force`` [N] with the lower chamber at ``rest_pressure``."""
        p0 = self.rest_pressure
        pa = (force + p0 * area_b) / area_a
        if pa >= p0:
            return pa, p0
        return p0, (p0 * area_a - force) / area_b

    def _hang_swing_load(self) -> None:
        """Rotate a swinging load's hinge so that the load hangs plumb."""
        mech = self.mech
        m, d = mech.model, mech.data
        qa = mech.qadr[mech.swing_joint]
        for _ in range(20):
            mujoco.mj_kinematics(m, d)
            b = mech.load_body
            r = d.xipos[b] - d.xpos[b]
            ang = math.atan2(r[0], -r[2])  # angle of the load from the downward vertical (about y)
            if abs(ang) < 1e-12:
                break
            d.qpos[qa] += ang  # positive y rotation moves +z towards +x: reduces the +x offset
        mujoco.mj_kinematics(m, d)

    # ------------------------------------------------------------------ stepping
    def _friction_forces(self, dt: float, v: np.ndarray) -> np.ndarray:
        n = len(self.machine.cylinders)
        fr = np.zeros(n)
        for f, sf in self.seal.items():
            idx = self._fn_cyl[f]
            st = self.hyd_state[f]
            fr[idx] = sf.step(self.fric_state[f], dt, v[idx], st.p_a, st.p_b)
        return fr

    def _bearing_torques(self, dt: float) -> None:
        mech = self.mech
        m, d = mech.model, mech.data
        nj = len(self._rev_joints)
        # joint loads: interaction force of each hinge's child body with its parent (from the
        # last step's rnePostConstraint, available because accelerometers are present)
        fint = d.cfrc_int[self._rev_child, 3:]
        axes = d.xaxis[[m.joint(n).id for n in self._rev_joints]]
        fn = np.linalg.norm(fint - np.einsum("ij,ij->i", fint, axes)[:, None] * axes, axis=1)
        w = d.qvel[self._rev_vadr]
        # closure pins: relative rate of the two bodies about the pin axis, load = efc force
        wc, fc = [], []
        eq_rows = np.flatnonzero(d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        for k, (a, b) in enumerate(mech.closure_sites):
            ba, bb = m.site_bodyid[a], m.site_bodyid[b]
            va = np.zeros(6)
            vb = np.zeros(6)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, ba, va, 0)
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, bb, vb, 0)
            ax = np.asarray(self.machine.closures[k].axis, dtype=float)
            ax_w = d.xmat[ba].reshape(3, 3) @ ax
            wc.append(float((va[:3] - vb[:3]) @ ax_w))
            rows = eq_rows[3 * k:3 * k + 3] if eq_rows.size >= 3 * (k + 1) else []
            fc.append(float(np.linalg.norm(d.efc_force[rows])) if len(rows) else 0.0)
        w_all = np.concatenate([w, wc])
        f_all = np.concatenate([fn, fc])
        tq = self.bearing.step(self.bear_state, dt, w_all, f_all)
        d.qfrc_applied[self._rev_vadr] -= tq[:nj]
        for k, (a, b) in enumerate(mech.closure_sites):
            ba, bb = m.site_bodyid[a], m.site_bodyid[b]
            ax_w = d.xmat[ba].reshape(3, 3) @ np.asarray(self.machine.closures[k].axis, dtype=float)
            t = tq[nj + k] * ax_w
            d.xfrc_applied[ba, 3:] -= t
            d.xfrc_applied[bb, 3:] += t

    def step(self, commands: dict[str, float], travel_speed: float | None = None) -> None:
        """Advance the plant by one mechanics step.

        Parameters
        ----------
        commands : dict
            Function → valve command u ∈ [−1, 1] (positive extends).
        travel_speed : float, optional
            Commanded travel speed [m/s] (positive forward); unchanged if None.
        """
        mech = self.mech
        m, d = mech.model, mech.data
        dt = self.timestep
        if travel_speed is not None:
            self.travel_speed = float(travel_speed)
        mech.travel_speed = self.travel_speed
        mujoco.mj_step1(m, d)
        v = d.qvel[mech.cyl_vadr]
        fr = self._friction_forces(dt, v) if self.seal else np.zeros(len(v))
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        force = np.zeros(len(v))
        for f in self.functions:
            idx = self._fn_cyl[f]
            force[idx] = self.hyd[f].cylinder_forces(self.hyd_state[f], fr[idx])
        d.qfrc_applied[mech.cyl_vadr] = force
        if self.bearing is not None:
            self._bearing_torques(dt)
        mech.apply_tyre_forces(dt)
        self._last = {"friction": fr, "force": force, "commands": dict(commands)}
        self._pre_step_hook()
        mujoco.mj_step2(m, d)
        s_new = d.qpos[mech.cyl_qadr]
        v_new = d.qvel[mech.cyl_vadr]
        for f in self.functions:
            idx = self._fn_cyl[f]
            self.hyd[f].step(self.hyd_state[f], dt, float(commands.get(f, 0.0)), s_new[idx], v_new[idx])
        self.time += dt
        self._k += 1
        self._post_step_hook()

    # hooks used by run() to sample consistently
    def _pre_step_hook(self) -> None:
        pass

    def _post_step_hook(self) -> None:
        pass

    # ------------------------------------------------------------------ sensors
    def _init_imu_fifo(self) -> None:
        self._imu_fifo.clear()
        lag = float(_get(self.effects, "imu_lag", 0.0))
        self._imu_lag_steps = int(round(lag / self.timestep))

    def _imu_measure(self) -> dict[str, np.ndarray]:
        """IMU outputs (all six axes + dgy) with the installed sensor errors, in sensor axes."""
        tru = self.mech.imu_true()
        out = {}
        an = float(_get(self.effects, "imu_noise", 0.0))
        for s in self.machine.imus:
            e = self.imu_errors[s.name]
            c, sn = math.cos(e["misalignment"]), math.sin(e["misalignment"])
            Rm = np.array([[c, 0, -sn], [0, 1, 0], [sn, 0, c]])  # sensor axes tilted about y
            acc = e["scale"] * (Rm @ tru[s.name]["acc"]) + e["bias"]
            gyr = Rm @ tru[s.name]["gyro"]
            dgy = Rm @ tru[s.name]["dgyro"]
            if an > 0:
                acc = acc + self.rng.normal(0.0, an, 3)
                gyr = gyr + self.rng.normal(0.0, an / 10.0, 3)
            out[s.name] = np.concatenate([acc, gyr, dgy])
        return out

    def _pressure_measure(self) -> dict[str, float]:
        mech = self.mech
        s = mech.strokes()
        v = mech.stroke_velocities()
        pn = float(_get(self.effects, "pressure_noise", 0.0))
        out = {}
        for f in self.functions:
            idx = self._fn_cyl[f]
            pa, pb = self.hyd[f].sensor_pressures(self.hyd_state[f], s[idx], v[idx])
            if pn > 0:
                pa += self.rng.normal(0.0, pn)
                pb += self.rng.normal(0.0, pn)
            out[f"p_{f}_a"] = pa
            out[f"p_{f}_b"] = pb
        return out

    # ------------------------------------------------------------------ running scenarios
    def run(self, scenario, progress: bool | None = None) -> tuple[Recording, GroundTruth]:
        """Simulate a scenario (:class:`dynweisys.sim.scenarios.Scenario`).

        Returns
        -------
        (Recording, GroundTruth)
            Sensor channels at ``output_rate`` and the truth at the same instants.
        """
        from .scenarios import Scenario  # noqa: F401  (type only; scenarios imports plant lazily)

        sc = scenario
        self.reset(strokes=sc.initial_strokes(), position=(0.0, 0.0), settle_time=sc.settle_time)
        dt = self.timestep
        n_sub = max(1, int(round(1.0 / (self.output_rate * dt))))
        n_out = int(math.floor(sc.duration * self.output_rate + 1e-9)) + 1
        total_steps = (n_out - 1) * n_sub + 1
        mach = self.machine
        rec = {f"p_{f}_{x}": np.full(n_out, np.nan) for f in self.functions for x in "ab"}
        for s in mach.imus:
            for ax in s.axes:
                rec[f"{s.name.lower()}_{ax}"] = np.full(n_out, np.nan)
            if "gy" in s.axes:
                rec[f"{s.name.lower()}_dgy"] = np.full(n_out, np.nan)
        rec["oil_temp"] = np.full(n_out, np.nan)
        tr_units = {}
        tr = {}

        def tch(name, unit):
            tr[name] = np.full(n_out, np.nan)
            tr_units[name] = unit

        for name, unit in (("payload_mass", "kg"), ("tool_mass", "kg"), ("payload_cog_x", "m"), ("payload_cog_y", "m"),
                           ("payload_cog_z", "m"), ("phi_bm", "rad"), ("phi_4", "rad"), ("phi_bm_rate", "rad/s"),
                           ("phi_4_rate", "rad/s"), ("chassis_pitch", "rad"), ("chassis_roll", "rad"),
                           ("chassis_x", "m"), ("travel_speed", "m/s"), ("closure_error", "m")):
            tch(name, unit)
        for c in mach.cylinders:
            tch(f"stroke_{c.name}", "m")
            tch(f"stroke_rate_{c.name}", "m/s")
            tch(f"force_{c.name}", "N")
            tch(f"friction_{c.name}", "N")
        for f in self.functions:
            tch(f"p_{f}_a_chamber", "Pa")
            tch(f"p_{f}_b_chamber", "Pa")
            tch(f"valve_{f}", "1")
            tch(f"stroke_ref_{f}", "m")
        for s in mach.imus:
            for j, ax in enumerate(("ax", "ay", "az")):
                tch(f"{s.name.lower()}_{ax}_true", "m/s^2")
                del j
        lag_steps = self._imu_lag_steps
        imu_buf: dict[int, dict] = {}
        imu_first = None
        mech = self.mech
        payload0 = mech.payload
        time = np.arange(n_out) * n_sub * dt
        cmds = {f: 0.0 for f in self.functions}
        sched = sc.payload_schedule
        pbar = None
        if progress or (progress is None and sc.duration > 120):
            try:
                from tqdm import tqdm

                pbar = tqdm(total=total_steps, desc=sc.name, unit="step", mininterval=1.0)
            except ImportError:  # pragma: no cover
                pbar = None
        fn_idx = [self._fn_cyl[f] for f in self.functions]
        for k in range(total_steps):
            t = k * dt
            # operator: stroke references → valve commands
            st_all = mech.data.qpos[mech.cyl_qadr]
            for f, idx in zip(self.functions, fn_idx, strict=True):
                s_ref, v_ref = sc.stroke_reference(f, t)
                cmds[f] = self.controller.command(f, s_ref, v_ref, float(st_all[idx].mean()))
            v_travel = sc.travel_speed(t)
            if sched:
                lm_, cog_ = sc.payload_at(t)
                mech.set_load(lm_, cog_)
            sample = k % n_sub == 0
            i = k // n_sub
            if sample:
                # state at t, before the step
                mujoco.mj_kinematics(mech.model, mech.data)
                self._sample_state(rec, tr, i, cmds, v_travel, sc, t)
            self.step(cmds, v_travel)
            # after the step: sensordata/accelerations belong to time t (the step's start)
            if (k + lag_steps) % n_sub == 0:
                imu_buf[k] = self._imu_measure()
                if imu_first is None:
                    imu_first = imu_buf[k]
            if sample:
                fr = self._last["friction"]
                fo = self._last["force"]
                for j, c in enumerate(mach.cylinders):
                    tr[f"friction_{c.name}"][i] = fr[j]
                    tr[f"force_{c.name}"][i] = fo[j]
                # the IMU on CAN delivers what it measured lag_steps ago
                km = k - lag_steps
                imu = imu_buf.pop(km) if km >= 0 else imu_first
                self._store_imu(rec, tr, i, imu, mech)
            if pbar is not None and k % 1000 == 0:
                pbar.update(1000)
        if pbar is not None:
            pbar.close()
        meta = {
            "machine": mach.name,
            "sample_rate": self.output_rate,
            "imu_axes": {s.name: list(s.axes) for s in mach.imus},
            "source": "dynweisys.sim",
            "scenario": sc.name,
            "notes": sc.description,
        }
        truth_meta = {
            "machine": mach.name,
            "scenario": sc.name,
            "seed": self.seed,
            "effects": effects_summary(self.effects),
            "as_built": self.mech.as_built,
            "payload": {"name": payload0.name, "mass": payload0.mass, "tool_mass": payload0.tool_mass,
                        "swing_length": payload0.swing_length},
            "terrain": effects_summary(mech.terrain),
            "imu_errors": {k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv) for kk, vv in v.items()}
                           for k, v in self.imu_errors.items()},
            "imu_lag": lag_steps * dt,
            "gravity": mech.gravity,
            "timestep": dt,
        }
        return (Recording(time, rec, meta=meta),
                GroundTruth(time, tr, meta=truth_meta, units=tr_units))

    def _sample_state(self, rec, tr, i, cmds, v_travel, sc, t) -> None:
        """Pressures (sensor taps) and truth at output sample i (state before the step)."""
        mech = self.mech
        mach = self.machine
        for key, val in self._pressure_measure().items():
            rec[key][i] = val
        rec["oil_temp"][i] = self.hyd_state[self.functions[0]].temperature
        tr["payload_mass"][i] = mech.load_mass()
        tr["tool_mass"][i] = mech.payload.tool_mass
        tr["payload_cog_x"][i], tr["payload_cog_y"][i], tr["payload_cog_z"][i] = mech.load_cog_k4()
        tr["phi_bm"][i] = mech.phi_bm
        tr["phi_4"][i] = mech.phi_4
        tr["phi_bm_rate"][i] = mech.data.qvel[mech.vadr[mach.j1]]
        tr["phi_4_rate"][i] = mech.data.qvel[mech.vadr[mach.j2]]
        p0, R = mech.chassis_pose()
        tr["chassis_pitch"][i] = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
        tr["chassis_roll"][i] = math.atan2(R[2, 1], R[2, 2])
        tr["chassis_x"][i] = p0[0]
        tr["travel_speed"][i] = v_travel
        tr["closure_error"][i] = mech.closure_error()
        st = mech.strokes()
        sv = mech.stroke_velocities()
        for j, c in enumerate(mach.cylinders):
            tr[f"stroke_{c.name}"][i] = st[j]
            tr[f"stroke_rate_{c.name}"][i] = sv[j]
        for f in self.functions:
            tr[f"p_{f}_a_chamber"][i] = self.hyd_state[f].p_a
            tr[f"p_{f}_b_chamber"][i] = self.hyd_state[f].p_b
            tr[f"valve_{f}"][i] = cmds[f]
            tr[f"stroke_ref_{f}"][i] = sc.stroke_reference(f, t)[0]

    def _store_imu(self, rec, tr, i, imu, mech) -> None:
        for s in self.machine.imus:
            vals = imu[s.name]
            key = s.name.lower()
            for j, ax in enumerate(_IMU_AXES):
                if ax in s.axes:
                    rec[f"{key}_{ax}"][i] = vals[j]
            if "gy" in s.axes:
                rec[f"{key}_dgy"][i] = vals[7]
        tru = mech.imu_true()
        for s in self.machine.imus:
            for j, ax in enumerate(("ax", "ay", "az")):
                tr[f"{s.name.lower()}_{ax}_true"][i] = tru[s.name]["acc"][j]


def _asdict(dc) -> dict:
    return {f.name: getattr(dc, f.name) for f in fields(dc)}


_ = field  # keep the import for dataclass users
