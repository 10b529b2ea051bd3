"""The plant: "the real loader" — MuJoCo mechanics + hydraulics + friction + sensors.

:class:`Plant` couples

- the closed-chain multibody model on tyres (:mod:`dynweisys.sim.mechanics`, MuJoCo),
- one :class:`~dynweisys.sim.hydraulics.HydraulicFunction` per hydraulic function (valve,
  lines, chamber pressures); its cylinder forces drive the prismatic stroke joints; a
  load-sensing pump (supply pressure = highest load pressure + margin) feeds the valves,
- seal friction (LuGre, :mod:`dynweisys.sim.friction`) on the strokes and bearing friction on
  the revolute joints and closure pins,
- hose forces (joint springs at J1/J2), oil mass in the cylinders, elastic deflection
  (compliant hinges in the boom and between tool carrier and payload),
- sensors (:mod:`dynweisys.sim.sensors`): the true pressures at the sensor taps (line drop,
  eq. A.22) and MuJoCo's accelerometers/gyros at the IMU sites (specific force in sensor axes)
  are buffered at ``true_rate`` and passed through the sensor models at the end of a run (noise,
  bias, scale, misalignment, the CAN delay of the IMUs against the analog pressures, 2.5),

and writes a :class:`~dynweisys.recording.Recording` (what a data logger would give) and a
separate :class:`~dynweisys.recording.GroundTruth`. Which effects are on comes from
:class:`~dynweisys.sim.effects.PlantEffects` (default: all off, an ideal plant).

Time stepping (one mechanics step ``dt`` ≈ 1 ms)::

    mj_step1                      kinematics at t
    friction(t), F_cyl = p(t)·A − F_fr   → qfrc_applied;  tyres → xfrc_applied
    mj_step2                      accelerations at t, sensors at t, integrate to t + dt
    hydraulics(t → t + dt) with the new stroke velocities (symplectic coupling)

The only use of the estimator's :class:`~dynweisys.model.LoaderModel` is to find the branch of
the closed chains for the initial assembly (``reset``); the MuJoCo model then closes its own
loops (Gauss–Newton on its own kinematics), and the initial pressures come from MuJoCo's own
statics (:meth:`Mechanics.static_cylinder_forces`), so the plant starts at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..machine import MachineSpec, read_machine_spec, reference_urdf
from ..recording import GroundTruth, Recording
from .effects import PlantEffects
from .friction import BearingFriction, SealFriction
from .hydraulics import HydraulicFunction, HydraulicFunctionParams, LineParams, ValveParams
from .mechanics import AsBuilt, Mechanics, Payload, Terrain, Tyres, build_mechanics
from .sensors import ImuSensor, PressureSensor

__all__ = ["Plant", "StrokeController", "effects_summary", "NOT_MODELLED"]

#: Effects of the registry that the plant accepts but does not simulate (listed in the truth).
NOT_MODELLED: tuple[str, ...] = ()


def _jsonable(v):
    if is_dataclass(v):
        return {f.name: _jsonable(getattr(v, f.name)) for f in fields(v)}
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (int, float, str, bool, type(None))):
        return v
    return repr(v)


def effects_summary(effects: Any) -> dict:
    """A JSON-serialisable description of an effects object (for the ground-truth meta)."""
    if effects is None:
        return {}
    if hasattr(effects, "to_dict"):
        return _jsonable(effects.to_dict())
    return _jsonable(effects)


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
    hold_tolerance : float
        While the reference stands still, errors below this leave the valve closed [m] (the
        operator lets go of the lever; no dithering around the target).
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
        Effect switches (default: all off).
    as_built : AsBuilt, optional
        Perturbation of the built machine; default from the effects ``inertia_error`` and
        ``extra_boom_mass`` (nominal when they are off).
    payload : Payload, optional
        Payload on the tool carrier (default none). With ``swinging_payload`` on, a rigid
        payload is hung from a hinge.
    terrain : Terrain, optional
        Ground (default flat).
    tyres : Tyres, optional
        Tyre parameters.
    seed : int
        Seeds the sensor noise (and, unless ``unit`` is given, the unit below).
    unit : int or None
        The installed machine unit: seeds the as-built draw and the sensors' realised errors
        (bias, scale, misalignment, zero offsets, gains), which a calibration finds and which stay
        with the machine from one recording to the next. None = ``seed``. A calibration record
        belongs to one unit: weigh that unit with it (``Plant(unit=1, seed=k)`` is the machine
        the committed records were made on, recorded again with other noise).
    timestep : float
        Mechanics step [s].
    output_rate : float
        Recording sample rate [Hz] (100 Hz like the thesis' CAN bus).
    true_rate : float
        Rate at which the true sensor signals are buffered for the sensor models [Hz].
    rest_pressure : float
        Pressure of the unloaded chamber at rest [Pa] (trapped oil behind a closed valve).
    hydraulics : dict, optional
        Overrides for :meth:`HydraulicFunctionParams.from_cylinders` (``oil=…``, ``supply=…``,
        ``valve=…``, ``line=…``), applied to every function before the effects.
    fixed_base : bool
        Weld the chassis to the ground (no tyres; for tests of the loader alone).
    supply : {"load_sensing", "constant_pressure"}
        Pump model. ``"load_sensing"`` (default; closed-centre load-sensing tractor hydraulics):
        the supply pressure follows the highest load pressure of the moving functions plus
        ``load_sensing_margin``, capped by the relief setting, updated every
        ``load_sensing_interval`` steps. ``"constant_pressure"``: the supply sits at the relief
        setting (sim.hydraulics' default), which throttles the whole pressure difference in the
        metering edges and pressurises the outlet side (≈ 0.56 (p_relief − p_A) on the rod side).
    load_sensing_margin : float
        LS margin Δp_LS [Pa] (15–25 bar usual).
    load_sensing_interval : int
        Update interval of the supply pressure [steps] (≈ the pump's response time scale).
    bearing_damping_limit : float
        Upper limit of the bearings' LuGre bristle damping σ1 [N m s/rad]: applied explicitly
        at dt = 1 ms, σ1 = 2e3 made the light bodies of the bucket linkage chatter at the step
        rate (period two steps), with elastic deflection and also without it on the empty
        loader, in every pose tried (the most with the bucket rolled back); the accelerometer
        sampled every second step then read a biased direction (0.16 rad on the tool carrier at
        μ = 0.12). None at 2e2 (the effective value is in the truth's ``effects_used``).

    Examples
    --------
    >>> from dynweisys.sim.mechanics import known_weight
    >>> p = Plant(payload=known_weight(1024), seed=1)
    >>> p.reset(phi_bm=-0.2, phi_4=0.1)
    >>> for _ in range(100):
    ...     p.step({"boom": 0.0, "bucket": 0.0})
    >>> bool(abs(p.mech.phi_bm + 0.2) < 1e-3)
    True
    """

    def __init__(self, urdf_path: str | Path | None = None, effects: PlantEffects | None = None,
                 as_built: AsBuilt | None = None, payload: Payload | None = None,
                 terrain: Terrain | None = None, tyres: Tyres | None = None, seed: int = 0,
                 unit: int | None = None, timestep: float = 1e-3, output_rate: float = 100.0, true_rate: float = 500.0,
                 rest_pressure: float = 5.0e5, hydraulics: dict | None = None, fixed_base: bool = False,
                 bearing_damping_limit: float = 200.0, supply: str = "load_sensing",
                 load_sensing_margin: float = 20.0e5, load_sensing_interval: int = 10):
        self.urdf_path = Path(urdf_path) if urdf_path is not None else reference_urdf()
        self.machine: MachineSpec = read_machine_spec(self.urdf_path)
        self.effects = PlantEffects() if effects is None else effects
        st = self.settings = self.effects.plant_settings()
        if as_built is None:
            kw = dict(st["as_built"])
            ie = getattr(self.effects, "inertia_error", None)
            if ie is not None and ie.enabled:
                kw["inertia_tolerance"] = ie.inertia_tolerance
            as_built = AsBuilt(**kw)
        self.as_built = as_built
        self.seed = int(seed)
        self.unit = self.seed if unit is None else int(unit)
        self.timestep = float(timestep)
        self.output_rate = float(output_rate)
        self.true_rate = float(true_rate)
        self.rest_pressure = float(rest_pressure)
        self._tyres = tyres
        self._fixed_base = bool(fixed_base)
        self.set_payload(payload, terrain)
        # ---- hydraulics per function
        hyd_over = dict(hydraulics or {})
        line = self.effects.line_params(hyd_over.pop("line", LineParams()))
        valve = self.effects.valve_params(hyd_over.pop("valve", ValveParams()))
        self.functions = self.machine.functions
        self.hyd = {
            f: HydraulicFunction(HydraulicFunctionParams.from_cylinders(self.machine.cylinders_of(f), line=line,
                                                                       valve=valve, **hyd_over))
            for f in self.functions
        }
        self._fn_cyl = {f: np.array([i for i, c in enumerate(self.machine.cylinders) if c.function == f])
                        for f in self.functions}
        if supply not in ("load_sensing", "constant_pressure"):
            raise ValueError(f"supply must be 'load_sensing' or 'constant_pressure', got {supply!r}")
        self.supply_mode = supply
        self.ls_margin = float(load_sensing_margin)
        self.ls_interval = max(1, int(load_sensing_interval))
        self._relief = {f: self.hyd[f].params.supply.relief_pressure for f in self.functions}
        self.pump_pressure = max(self._relief.values())
        self._step_count = 0
        self._force_maps = [(f, self._fn_cyl[f], self.hyd[f].params.area_a, self.hyd[f].params.area_b)
                            for f in self.functions]
        # ---- friction
        sp = st.get("seal_friction")
        self.seal = {f: SealFriction.from_cylinders(self.machine.cylinders_of(f), sp) for f in self.functions} if sp else {}
        bp = st.get("bearing_friction")
        if bp and bp.bristle_damping > bearing_damping_limit:
            # explicit bristle damping on the light bodies of the bucket linkage is unstable at
            # dt = 1 ms (measured: chatter at 2e3, none at 2e2; see bearing_damping_limit)
            bp = replace(bp, bristle_damping=float(bearing_damping_limit))
        self.bearing = BearingFriction(bp) if bp else None
        # ---- controller
        v_full = {f: self.hyd[f].params.supply.pump_flow / float(self.hyd[f].params.area_a.sum())
                  for f in self.functions}
        self.controller = StrokeController(v_full)
        # ---- sensors: realised errors drawn once per plant (the installed units)
        rng_s = np.random.default_rng([self.unit, 11])
        self.imus = {s.name: ImuSensor(s, self.effects.imu_params(rng_s), np.random.default_rng([self.seed, 12, i]))
                     for i, s in enumerate(self.machine.imus)}
        self.pressure_sensors = {}
        for i, f in enumerate(self.functions):
            for j, side in enumerate("ab"):
                self.pressure_sensors[f"p_{f}_{side}"] = PressureSensor(
                    self.effects.pressure_sensor_params(rng_s), np.random.default_rng([self.seed, 13, i, j]))
        self.time = 0.0
        self.travel_speed = 0.0
        self.hyd_state: dict = {}
        self.fric_state: dict = {}
        self.bear_state = None
        self._q_hose = None
        self._last: dict = {}

    # ------------------------------------------------------------------ set-up
    def set_payload(self, payload: Payload | None, terrain: Terrain | None = None) -> None:
        """(Re)build the MuJoCo model with another payload (and terrain); the as-built draw is
        the same (same seed). With ``swinging_payload`` on, a rigid payload is hung from a hinge."""
        st = self.settings
        payload = Payload() if payload is None else payload
        self._payload_requested = payload
        sw = st.get("swinging_payload")
        if sw and payload.swing_length <= 0 and payload.mass > 0:
            payload = replace(payload, swing_length=float(sw["swing_length"]),
                              swing_damping=float(sw["swing_damping"]))
        self.elastic = st.get("elastic_deflection")
        self.mech: Mechanics = build_mechanics(self.machine, self.as_built, payload, terrain, self._tyres,
                                               timestep=self.timestep, seed=self.unit,
                                               fixed_base=self._fixed_base, elastic=self.elastic)
        m = self.mech.model
        # bearings: every hinge of the loader (not the compliant hinges of elastic deflection)
        self._rev_joints = [n for n in self.mech.loader_joints
                            if m.jnt_type[m.joint(n).id] == mujoco.mjtJoint.mjJNT_HINGE
                            and n not in self.mech.bend_joints]
        self._rev_vadr = np.array([self.mech.vadr[n] for n in self._rev_joints])
        self._rev_jid = np.array([m.joint(n).id for n in self._rev_joints])
        self._rev_child = np.array([m.jnt_bodyid[j] for j in self._rev_jid])
        self._closure_bodies = [(int(m.site_bodyid[a]), int(m.site_bodyid[b])) for a, b in self.mech.closure_sites]
        self._cb_a = np.array([a for a, _ in self._closure_bodies])
        self._cb_b = np.array([b for _, b in self._closure_bodies])
        self._closure_axes_arr = np.array([np.asarray(c.axis, dtype=float) for c in self.machine.closures])
        # body × closure incidence: −1 on body a, +1 on body b (pin friction torque pairs)
        self._closure_incidence = np.zeros((m.nbody, len(self._closure_bodies)))
        for k, (a, b) in enumerate(self._closure_bodies):
            self._closure_incidence[a, k] -= 1.0
            self._closure_incidence[b, k] += 1.0
        self._j1_rev = self._rev_joints.index(self.machine.j1) if self.machine.j1 in self._rev_joints else None
        # ---- hose forces (joint springs about the assembly pose) and oil mass
        self.hose = st.get("hose_stiffness")
        self.oil_density = st.get("oil_mass_density")
        self._barrels = [int(m.jnt_bodyid[m.joint(c.joint).id]) for c in self.machine.cylinders]  # rod bodies
        self._barrels = [int(m.body_parentid[b]) for b in self._barrels]
        self._barrel_mass0 = m.body_mass[self._barrels].copy()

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
            Simulate this long with closed valves before returning (bristles, tyres) [s]; the
            clock is then reset to 0.
        """
        from ..model import LoaderModel

        mech = self.mech
        m, d = mech.model, mech.data
        mujoco.mj_resetData(m, d)
        lm = self.__dict__.get("_loader_model")
        if lm is None:
            lm = self._loader_model = LoaderModel(self.urdf_path)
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
        self._update_oil_mass()
        mech.settle_chassis()
        forces = mech.static_cylinder_forces()  # also deflects the compliant hinges, if any
        if self.elastic:
            mech.set_bend_damping(float(self.elastic.get("damping_ratio", 0.05)))
        strokes_now = mech.strokes()
        temp = float(self.settings.get("oil_temperature", 323.15))
        self.hyd_state = {}
        for f in self.functions:
            P = self.hyd[f].params
            pa, pb = self._rest_pressures(forces[f], float(P.area_a.sum()), float(P.area_b.sum()))
            self.hyd_state[f] = self.hyd[f].initial_state(strokes_now[self._fn_cyl[f]], p_a=pa, p_b=pb,
                                                          temperature=temp)
        self.fric_state = {f: self.seal[f].initial_state() for f in self.seal}
        self.bear_state = (self.bearing.initial_state(len(self._rev_joints) + len(mech.closure_sites))
                           if self.bearing else None)
        self._q_hose = (mech.phi_bm, mech.phi_4)
        self._step_count = 0
        self.time = 0.0
        self.travel_speed = 0.0
        n = len(self.machine.cylinders)
        self._last = {"friction": np.zeros(n), "force": np.zeros(n), "bearing": 0.0, "ground": 0.0}
        mujoco.mj_forward(m, d)
        if settle_time > 0:
            for _ in range(int(round(settle_time / self.timestep))):
                self.step({f: 0.0 for f in self.functions})
            self.time = 0.0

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
            ang = math.atan2(r[0], -r[2])  # load angle from the downward vertical, about +y
            if abs(ang) < 1e-12:
                break
            d.qpos[qa] += ang
        mujoco.mj_kinematics(m, d)

    def _update_oil_mass(self) -> None:
        """Oil mass of each cylinder added to its barrel (at the barrel's CoG; 4.5.2.2)."""
        if not self.oil_density:
            return
        m = self.mech.model
        s = self.mech.strokes()
        for f in self.functions:
            idx = self._fn_cyl[f]
            oil = self.hyd[f].oil_mass(s[idx]) * (self.oil_density / self.hyd[f].params.oil.density)
            for k, i in enumerate(idx):
                m.body_mass[self._barrels[i]] = self._barrel_mass0[i] + oil[k]

    # ------------------------------------------------------------------ stepping
    def _friction_forces(self, dt: float, v: np.ndarray) -> np.ndarray:
        fr = np.zeros(len(v))
        for f, sf in self.seal.items():
            idx = self._fn_cyl[f]
            st = self.hyd_state[f]
            fr[idx] = sf.step(self.fric_state[f], dt, v[idx], st.p_a, st.p_b)
        return fr

    def _bearing_torques(self, dt: float) -> float:
        """Bearing friction (A.9) at every hinge and closure pin; returns the J1 torque [N m]."""
        mech = self.mech
        d = mech.data
        nj = len(self._rev_joints)
        # hinge loads: interaction force of each hinge's child body with its parent (from the
        # last step's rnePostConstraint, computed because accelerometers are present)
        fint = d.cfrc_int[self._rev_child, 3:]
        axes = d.xaxis[self._rev_jid]
        fn = np.linalg.norm(fint - (fint * axes).sum(axis=1)[:, None] * axes, axis=1)
        w = d.qvel[self._rev_vadr]
        # closure pins: relative rate of the two bodies about the pin axis (cvel: world angular
        # velocity first); load = magnitude of the connect constraint's force
        ba, bb = self._cb_a, self._cb_b
        axw = np.einsum("kij,kj->ki", d.xmat[ba].reshape(-1, 3, 3), self._closure_axes_arr)
        wc = ((d.cvel[ba, :3] - d.cvel[bb, :3]) * axw).sum(axis=1)
        nc = len(ba)
        # MuJoCo orders the constraint rows equality-first: the connect rows are the first 3 nc
        if d.nefc >= 3 * nc and d.efc_type[3 * nc - 1] == mujoco.mjtConstraint.mjCNSTR_EQUALITY:
            fc = np.linalg.norm(d.efc_force[:3 * nc].reshape(nc, 3), axis=1)
        else:
            fc = np.zeros(nc)
        tq = self.bearing.step(self.bear_state, dt, np.concatenate([w, wc]), np.concatenate([fn, fc]))
        d.qfrc_applied[self._rev_vadr] -= tq[:nj]
        d.xfrc_applied[:, 3:] += self._closure_incidence @ (tq[nj:, None] * axw)
        return float(tq[self._j1_rev]) if self._j1_rev is not None else 0.0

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
        if self.supply_mode == "load_sensing" and self._step_count % self.ls_interval == 0:
            self._update_supply(commands)
        self._step_count += 1
        mujoco.mj_step1(m, d)
        v = d.qvel[mech.cyl_vadr]
        fr = self._friction_forces(dt, v) if self.seal else np.zeros(len(v))
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        # F = p_A A_A − p_B A_B − F_friction per cylinder (eq. 4.1, as HydraulicFunction.cylinder_forces)
        force = np.empty(len(v))
        for f, idx, aa, ab in self._force_maps:
            st = self.hyd_state[f]
            force[idx] = st.p_a * aa - st.p_b * ab - fr[idx]
        d.qfrc_applied[mech.cyl_vadr] = force
        tq_b = self._bearing_torques(dt) if self.bearing is not None else 0.0
        if self.hose:
            d.qfrc_applied[mech.vadr[self.machine.j1]] -= self.hose[0] * (mech.phi_bm - self._q_hose[0])
            d.qfrc_applied[mech.vadr[self.machine.j2]] -= self.hose[1] * (mech.phi_4 - self._q_hose[1])
        mech.apply_tyre_forces(dt)
        f_ground = mech.apply_ground_support()
        self._last = {"friction": fr, "force": force, "bearing": tq_b, "ground": f_ground}
        mujoco.mj_step2(m, d)
        s_new = d.qpos[mech.cyl_qadr]
        v_new = d.qvel[mech.cyl_vadr]
        for f in self.functions:
            idx = self._fn_cyl[f]
            self.hyd[f].step(self.hyd_state[f], dt, float(commands.get(f, 0.0)), s_new[idx], v_new[idx])
        self.time += dt

    def _update_supply(self, commands: dict[str, float]) -> None:
        """Load-sensing pump: supply pressure = max load pressure of the functions whose valve is
        open (the chamber being fed) + margin, capped by each function's relief setting."""
        loads = []
        for f in self.functions:
            u = float(commands.get(f, 0.0))
            if abs(u) > self.hyd[f].params.valve.deadband:
                st = self.hyd_state[f]
                loads.append(st.p_a if u > 0 else st.p_b)
        p_ls = (max(loads) if loads else 0.0) + self.ls_margin
        self.pump_pressure = p_ls
        for f in self.functions:
            P = self.hyd[f].params
            target = min(p_ls, self._relief[f])
            if abs(P.supply.relief_pressure - target) > 1e3:
                self.hyd[f].params = replace(P, supply=replace(P.supply, relief_pressure=target))

    # ------------------------------------------------------------------ true sensor signals
    def stroke_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """Map from the function stroke rates to all loader joint rates at the present pose.

        Returns
        -------
        T : ndarray (n_loader_joints, n_functions)
            q̇_loader = T ṡ (ṡ: one stroke rate per function), from the null space of MuJoCo's
            closure Jacobian.
        vadr : ndarray (n_loader_joints,)
            The dof addresses the rows of T refer to.
        """
        mech = self.mech
        J = mech.closure_jacobian_loader()
        if mech.bend_joints:  # compliant hinges held rigid
            cols = {n: i for i, n in enumerate(mech.loader_joints)}
            hold = np.zeros((len(mech.bend_joints), J.shape[1]))
            for r, n in enumerate(mech.bend_joints):
                hold[r, cols[n]] = 1.0
            J = np.vstack([J, hold])
        _, sv, vt = np.linalg.svd(J)
        rank = int(np.sum(sv > 1e-9 * sv[0]))
        N = vt[rank:].T
        vadr = np.array([mech.vadr[n] for n in mech.loader_joints])
        pos = {int(v): i for i, v in enumerate(vadr)}
        rows = [pos[mech.vadr[self.machine.cylinders_of(f)[0].joint]] for f in self.functions]
        T = N @ np.linalg.inv(N[rows])
        return T, vadr

    def reduced_mass_matrix(self) -> np.ndarray:
        """Mass matrix of the loader in stroke coordinates, Tᵀ M T [kg] (chassis held), from
        MuJoCo's joint-space inertia matrix (``mj_fullM``) at the present pose."""
        m, d = self.mech.model, self.mech.data
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        if hasattr(d, "qM"):  # MuJoCo 3.x signature
            mujoco.mj_fullM(m, M, d.qM)
        else:  # MuJoCo 4.x
            mujoco.mj_fullM(m, d, M)
        T, vadr = self.stroke_coordinates()
        return T.T @ M[np.ix_(vadr, vadr)] @ T

    def true_pressures(self) -> np.ndarray:
        """Pressures at the sensor taps [Pa]: (p_A, p_B) per function, in function order."""
        mech = self.mech
        s = mech.data.qpos[mech.cyl_qadr]
        v = mech.data.qvel[mech.cyl_vadr]
        out = []
        for f in self.functions:
            idx = self._fn_cyl[f]
            out.extend(self.hyd[f].sensor_pressures(self.hyd_state[f], s[idx], v[idx]))
        return np.array(out)

    def true_imu(self) -> np.ndarray:
        """(n_imu, 6): specific force [m/s²] and angular rate [rad/s] in the nominal sensor axes
        (valid after a step for the step's start, see the module docstring)."""
        d = self.mech.data
        out = np.empty((len(self.machine.imus), 6))
        for i, s in enumerate(self.machine.imus):
            a = self.mech.sensor_adr[(s.name, "acc")]
            g = self.mech.sensor_adr[(s.name, "gyro")]
            out[i, :3] = d.sensordata[a:a + 3]
            out[i, 3:] = d.sensordata[g:g + 3]
        return out

    # ------------------------------------------------------------------ running scenarios
    def run(self, scenario, progress: bool | None = None) -> tuple[Recording, GroundTruth]:
        """Simulate a scenario (:class:`dynweisys.sim.scenarios.Scenario`).

        The scenario's payload and terrain replace the plant's (the model is rebuilt if the
        payload differs); its ``effects``/``as_built`` are not used (they belong to the plant:
        pass them when constructing it, as :func:`~dynweisys.sim.scenarios.simulate_main` does).

        Parameters
        ----------
        scenario : Scenario
            References, schedules, duration.
        progress : bool, optional
            Show a tqdm progress bar (default: for runs longer than 2 simulated minutes).

        Returns
        -------
        (Recording, GroundTruth)
            Sensor channels at ``output_rate`` and the truth at the same instants.
        """
        sc = scenario
        if sc.payload != self._payload_requested:
            self.set_payload(sc.payload, sc.terrain)
        if sc.terrain != self.mech.terrain:
            self.mech.terrain = sc.terrain
        self.reset(strokes=sc.initial_strokes(), settle_time=sc.settle_time)
        mech, mach = self.mech, self.machine
        dt = self.timestep
        n_sub = max(1, int(round(1.0 / (self.output_rate * dt))))
        n_true = max(1, int(round(1.0 / (self.true_rate * dt))))
        n_out = int(math.floor(sc.duration * self.output_rate + 1e-9)) + 1
        total_steps = (n_out - 1) * n_sub + 1
        n_tr = (total_steps - 1) // n_true + 1
        t_true = np.arange(n_tr) * n_true * dt
        buf_p = np.empty((n_tr, 2 * len(self.functions)))
        buf_imu = np.empty((n_tr, len(mach.imus), 6))
        tr: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}

        def tch(name, unit):
            tr[name] = np.full(n_out, np.nan)
            units[name] = unit

        for name, unit in (("payload_mass", "kg"), ("tool_mass", "kg"), ("payload_cog_x", "m"),
                           ("payload_cog_y", "m"), ("payload_cog_z", "m"), ("phi_bm", "rad"), ("phi_4", "rad"),
                           ("phi_bm_rate", "rad/s"), ("phi_4_rate", "rad/s"), ("chassis_pitch", "rad"),
                           ("chassis_roll", "rad"), ("chassis_x", "m"), ("travel_speed", "m/s"),
                           ("closure_error", "m"), ("bearing_friction_j1", "Nm"),
                           ("load_ground_force", "N"), ("payload_supported", "1"), ("pump_pressure", "Pa")):
            tch(name, unit)
        for name in mech.bend_joints:
            tch(name, "rad")
        for c in mach.cylinders:
            tch(f"stroke_{c.name}", "m")
            tch(f"stroke_rate_{c.name}", "m/s")
            tch(f"force_{c.name}", "N")
            tch(f"friction_{c.name}", "N")
        for f in self.functions:
            for side in "ab":
                tch(f"p_{f}_{side}_chamber", "Pa")
                tch(f"p_{f}_{side}_sensor_true", "Pa")
            tch(f"valve_{f}", "1")
            tch(f"stroke_ref_{f}", "m")
        for s in mach.imus:
            for ax in ("ax", "ay", "az"):
                tch(f"{s.name.lower()}_{ax}_true", "m/s^2")
            for ax in ("gx", "gy", "gz"):
                tch(f"{s.name.lower()}_{ax}_true", "rad/s")
        cmds = {f: 0.0 for f in self.functions}
        fn_idx = [self._fn_cyl[f] for f in self.functions]
        pbar = None
        if progress or (progress is None and sc.duration > 120):
            try:
                from tqdm import tqdm

                pbar = tqdm(total=total_steps, desc=sc.name, unit="step", mininterval=1.0)
            except ImportError:  # pragma: no cover
                pbar = None
        for k in range(total_steps):
            t = k * dt
            st_all = mech.data.qpos[mech.cyl_qadr]
            for f, idx in zip(self.functions, fn_idx, strict=True):
                s_ref, v_ref = sc.stroke_reference(f, t)
                cmds[f] = self.controller.command(f, s_ref, v_ref, float(sum(st_all[idx])) / len(idx))
            v_travel = sc.travel_speed(t)
            if sc.payload_schedule:
                mech.set_load(*sc.payload_at(t))
            sample = k % n_sub == 0
            i = k // n_sub
            if k % n_true == 0:
                buf_p[k // n_true] = self.true_pressures()
            if sample:
                mujoco.mj_kinematics(mech.model, mech.data)
                self._sample_truth(tr, i, cmds, v_travel, sc, t)
                if self.oil_density:
                    self._update_oil_mass()
            self.step(cmds, v_travel)
            if k % n_true == 0:
                buf_imu[k // n_true] = self.true_imu()
            if sample:
                for j, c in enumerate(mach.cylinders):
                    tr[f"friction_{c.name}"][i] = self._last["friction"][j]
                    tr[f"force_{c.name}"][i] = self._last["force"][j]
                tr["bearing_friction_j1"][i] = self._last["bearing"]
                tr["load_ground_force"][i] = self._last["ground"]
                w = mech.load_mass() * mech.gravity
                tr["payload_supported"][i] = 1.0 - min(self._last["ground"] / w, 1.0) if w > 0 else 1.0
            if pbar is not None and k % 1000 == 0:
                pbar.update(min(1000, total_steps - k))
        if pbar is not None:
            pbar.close()
        time = np.arange(n_out) * n_sub * dt
        # true signals at the output instants (truth) and through the sensor models (recording)
        rec: dict[str, np.ndarray] = {}
        for j, key in enumerate(f"p_{f}_{s}" for f in self.functions for s in "ab"):
            tr[f"{key}_sensor_true"][:] = np.interp(time, t_true, buf_p[:, j])
            rec[key] = self.pressure_sensors[key].measure(t_true, buf_p[:, j], t_out=time)
        for i, s in enumerate(mach.imus):
            key = s.name.lower()
            for j, ax in enumerate(("ax", "ay", "az", "gx", "gy", "gz")):
                tr[f"{key}_{ax}_true"][:] = np.interp(time, t_true, buf_imu[:, i, j])
            out = self.imus[s.name].measure(t_true, buf_imu[:, i, :3], buf_imu[:, i, 3:], t_out=time)
            for ax, val in out.items():
                if ax != "t":
                    rec[f"{key}_{ax}"] = val
        rec["oil_temp"] = np.full(n_out, self.hyd_state[self.functions[0]].temperature)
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
            "unit": self.unit,
            "effects": effects_summary(self.effects),
            "effects_on": list(self.effects.enabled_effects()),
            "effects_used": {"bearing_friction": _jsonable(self.bearing.params) if self.bearing else None,
                             "seal_friction": _jsonable(self.settings.get("seal_friction"))},
            "not_modelled": [n for n in NOT_MODELLED if self.effects.is_on(n)],
            "as_built": _jsonable(self.as_built),
            "as_built_draw": _jsonable(mech.as_built),
            "payload": _jsonable(mech.payload),
            "terrain": _jsonable(mech.terrain),
            "imu_params": {n: _jsonable(s.params) for n, s in self.imus.items()},
            "pressure_sensor_params": {n: _jsonable(s.params) for n, s in self.pressure_sensors.items()},
            "gravity": mech.gravity,
            "supply": {"mode": self.supply_mode, "load_sensing_margin": self.ls_margin},
            "timestep": dt,
            "true_rate": self.true_rate,
        }
        return Recording(time, rec, meta=meta), GroundTruth(time, tr, meta=truth_meta, units=units)

    def _sample_truth(self, tr, i, cmds, v_travel, sc, t) -> None:
        """Ground truth at output sample i (state at t, before the step)."""
        mech, mach = self.mech, self.machine
        d = mech.data
        tr["payload_mass"][i] = mech.load_mass()
        tr["tool_mass"][i] = mech.payload.tool_mass
        tr["payload_cog_x"][i], tr["payload_cog_y"][i], tr["payload_cog_z"][i] = mech.load_cog_k4()
        tr["phi_bm"][i] = mech.phi_bm
        tr["phi_4"][i] = mech.phi_4
        tr["phi_bm_rate"][i] = d.qvel[mech.vadr[mach.j1]]
        tr["phi_4_rate"][i] = d.qvel[mech.vadr[mach.j2]]
        p0, R = mech.chassis_pose()
        tr["chassis_pitch"][i] = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
        tr["chassis_roll"][i] = math.atan2(R[2, 1], R[2, 2])
        tr["chassis_x"][i] = p0[0]
        tr["travel_speed"][i] = v_travel
        tr["closure_error"][i] = mech.closure_error()
        tr["pump_pressure"][i] = self.pump_pressure if self.supply_mode == "load_sensing" else max(self._relief.values())
        for n in mech.bend_joints:
            tr[n][i] = mech.joint_value(n)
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
