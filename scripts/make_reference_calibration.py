"""Make a machine's calibration record ``calibration/<machine>.toml`` from simulated manoeuvres.

Default machine: the reference loader (``calibration/jd683_nsl.toml``); ``--machine URDF`` runs the
same chain on any machine description (e.g. ``urdf/wheel_loader_zbar.urdf``). Every
machine-specific number comes from the description: the test weight is a fixed fraction of the
rated capacity (the thesis' 1024 kg on the JD 683's 2000 kg), the poses and the common-system
stroke point are fractions of the stroke ranges.

The plant (:mod:`dynweisys.sim`) plays "the real machine" with every realistic effect and the
as-built perturbation on and sensor noise on; this script is the operator: it drives the
calibration manoeuvres, notes what it knows about them (poses at the end stops, the machine
levelled and measured with an inclinometer in the first pose, the known test weights), and runs
the calibration procedures of :mod:`dynweisys.calibration.procedures` on the *recordings only*.
The procedures never see the plant or its ground truth; :func:`compare_with_truth` (an
evaluation, printed at the end) does.

Order (each step uses the previous ones): pressure-sensor zero and span (depressurised lines at 0,
5 and 150 bar) and range floor (a cavitating chamber reads the floor, 0 bar) → IMU output (3.6: the units on a dividing head, offsets and scales) → IMU mounting
(3.5; static poses on level ground and on ±5° ramps, a boom inclinometer in each, the bench's
offsets and scales held) → line drop of the boom and the bucket without friction (A.8; speed runs
with the oil at 30 °C and at 50 °C, which separate the drop from the viscous seal friction) → friction
with that line drop (4.1.2.2; empty movements at four speeds plus slow up/down pairs with the test
weight (1024 kg on the reference loader) and a heavy one (0.9 of the capacity), the further
seal-load levels that separate k1..k3) → line drop with that friction → friction again → reduced
model with friction and line drop compensated (4.6.2–4.6.4) → common system (A.7) → time lag
(2.5: the pressure delay that aligns the pressures with the CAN IMUs, weighed with the record of
the previous steps on the empty speed runs).

Usage::

    python scripts/make_reference_calibration.py [--machine urdf/jd683_nsl.urdf]
        [--out calibration/<machine>.toml] [--work /tmp/<machine>_calibration] [--seed 1]
        [--jobs 2] [--reuse] [--no-compare]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from dynweisys.calibration.procedures import (
    CavitationCalibration,
    CommonSystemCalibration,
    FrictionCalibration,
    ImuCalibration,
    ImuOutputCalibration,
    LineDropCalibration,
    PressureOffsetCalibration,
    ReducedModelCalibration,
    TimeLagCalibration,
    build_record,
)
from dynweisys.machine import MachineSpec, read_machine_spec, reference_urdf
from dynweisys.model import GRAVITY, LoaderModel
from dynweisys.recording import load_ground_truth, load_recording, save_ground_truth, save_recording

#: The known test weight as a fraction of the rated capacity (thesis A.7 and 4.1.2.2: 1024 kg on the
#: JD 683's 2000 kg); used for the common-system lifts (with the empty loader) and the loaded
#: friction movements.
TEST_WEIGHT_FRACTION = 0.512
#: A second, heavy test weight for the friction plane, as a fraction of the rated capacity.
HEAVY_TEST_WEIGHT_FRACTION = 0.9
#: Stroke point of the common-system calibration as fractions of the boom's and the bucket's stroke
#: ranges (thesis A.7: 1.167 m and 1.202 m on the JD 683).
COMMON_STROKE_FRACTIONS = (0.4345, 0.1264)
#: Static poses (boom, bucket) as fractions of the stroke range; 0/1 are the end stops (margin 0).
POSES = ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0), (0.3, 0.3), (0.5, 0.7), (0.7, 0.4),
         (0.4, 0.9), (0.6, 0.1))
#: The machine parked on a ramp of each slope [°] (driven up forwards, then turned round), with a
#: few static poses there: the chassis IMU sees gravity ±5° off its level direction, which
#: separates its mounting angle from its x offset and determines its x scale (on level ground the
#: three are one number, the tilt). The reversal method of inclinometer calibration.
RAMP_SLOPES_DEG = (5.0, -5.0)
RAMP_POSES = ((0.3, 0.3), (0.7, 0.4), (0.5, 0.8))
#: Known pressure in the relieved lines of the second zero recording [Pa] (5 bar, reference gauge).
REFERENCE_PRESSURE = 5.0e5
#: Known pressure of the third one [Pa]: a hand pump and a reference gauge near working pressure
#: (150 bar) calibrate the sensors' span (a 0.25 %-class sensor is up to ≈ 0.5 % off in gain, which
#: the 0–5 bar pair cannot see: −20 kg of a 1500-kg payload on the wheel loader).
REFERENCE_PRESSURE_HIGH = 150.0e5
#: Error of the reference gauge (1 σ, relative to its reading): a 0.1-class test gauge.
REFERENCE_GAUGE_SIGMA = 0.0005
DWELL = 4.0  # [s] per static pose
INCLINOMETER_SIGMA_DEG = 0.05  # [°] error of a digital inclinometer reading (1 σ)
IMU_FIT_SCALE = True  # fit the IMUs' scale factors where the poses determine them
SETTLE = 1.5  # [s] left out after arriving at a pose
#: [s] left out before the next move of a static pose: the scenario's stroke reference is smoothed
#: around its waypoints, so the next move starts ≈ 0.2 s before the hold's nominal end. Those
#: samples (parts accelerating, mean specific force ≠ gravity) made every S4 pose look
#: "vibrating" (gyro std up to 0.1 rad/s) and biased the pose means
POSE_END_MARGIN = 0.5
#: Fixture angles of the IMU bench test [°] (thesis 3.6: the units turned to known angles against
#: gravity on a dividing head): every axis at +g and −g, plus the diagonals.
BENCH_ANGLES_DEG = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
#: Angle error of the dividing head (1 σ) [°].
BENCH_ANGLE_SIGMA_DEG = 0.01
BENCH_DURATION = 5.0  # [s] per position
#: Oil temperature of the second set of speed runs [K] (the warm machine after an hour's work; the
#: first set runs at the plant's realistic 30 °C). Only the line drop scales with the viscosity
#: (eq. A.19): the pair separates it from the viscous seal friction, which eq. A.26 sees with it.
WARM_OIL_TEMPERATURE = 323.15


# ------------------------------------------------------------------------------------ machine
def _urdf(machine) -> Path:
    return Path(machine) if machine is not None else reference_urdf()


def known_test_weight(spec: MachineSpec) -> float:
    """The known test weight [kg]: TEST_WEIGHT_FRACTION of the rated capacity, to 1 kg."""
    if not math.isfinite(spec.capacity):
        raise ValueError(f"{spec.urdf_path}: the machine declares no capacity (<machine capacity=...>)")
    return float(round(TEST_WEIGHT_FRACTION * spec.capacity))


def heavy_test_weight(spec: MachineSpec) -> float:
    """The heavy test weight of the friction manoeuvres [kg]: HEAVY_TEST_WEIGHT_FRACTION of the capacity."""
    return float(round(HEAVY_TEST_WEIGHT_FRACTION * spec.capacity))


def common_payloads(spec: MachineSpec) -> tuple[float, float]:
    """Known payloads of the common-system lifts [kg]: the empty loader and the test weight."""
    return (0.0, known_test_weight(spec))


def common_strokes(spec: MachineSpec) -> tuple[float, float]:
    """Boom and bucket strokes [m] of the common-system point (COMMON_STROKE_FRACTIONS)."""
    out = []
    for fn, frac in zip(spec.functions[:2], COMMON_STROKE_FRACTIONS, strict=True):
        c = spec.cylinders_of(fn)[0]
        out.append(round(c.stroke_min + frac * (c.stroke_max - c.stroke_min), 4))
    return out[0], out[1]


# ------------------------------------------------------------------------------------ manoeuvres
def _scenarios(seed: int, machine=None) -> dict:
    """The calibration manoeuvres: name → (Scenario, extra operator notes)."""
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.mechanics import known_weight, no_payload

    urdf = _urdf(machine)
    m = read_machine_spec(urdf)
    fb, fk = m.functions[0], m.functions[1]
    test_mass = known_test_weight(m)
    out = {}
    def poses(sequence, **kw):
        """A static-pose manoeuvre: (builder, the hold windows after settling)."""
        b = S.ScenarioBuilder(m, {fb: sequence[0][0], fk: sequence[0][1]}, **kw)
        windows = []
        b.hold(DWELL)
        windows.append((b.t - DWELL + SETTLE, b.t))
        for pb, pk in sequence[1:]:
            b.move(0.06, **{fb: pb, fk: pk}).hold(DWELL)
            windows.append((b.t - DWELL + SETTLE, b.t))
        return b, windows

    # static poses for the IMUs; the cylinders go onto their end stops (margin 0)
    b, windows = poses(POSES, margin=0.0)
    out["imu_poses"] = (b.build("imu_poses", payload=no_payload(), seed=seed,
                                description="calibration: static poses incl. end stops"), {"windows": windows})
    for deg in RAMP_SLOPES_DEG:
        b, windows = poses(RAMP_POSES)
        name = _ramp_name(deg)
        out[name] = (b.build(name, payload=no_payload(), seed=seed, terrain=S.Terrain(slope_x=math.radians(deg)),
                             description=f"calibration: static poses on a {deg:+.0f}° ramp"), {"windows": windows})
    out["boom_slow"] = (S.calibration_slow_boom(seed=seed, urdf_path=urdf), {})
    out["boom_speeds"] = (S.calibration_speeds(seed=seed, urdf_path=urdf), {})
    b = S.ScenarioBuilder(m, {fb: 0.45, fk: 0.15})
    b.hold(2.0)
    for v in (0.015, 0.03, 0.06, 0.10):
        b.move(v, **{fk: 0.85}).hold(1.5).move(v, **{fk: 0.15}).hold(1.5)
    out["bucket_speeds"] = (b.build("bucket_speeds", payload=no_payload(), seed=seed,
                                    description="calibration: bucket up/down at several speeds"), {})
    # the same speed runs with the oil warm
    warm = {"oil_temperature": WARM_OIL_TEMPERATURE}
    out["boom_speeds_warm"] = (S.calibration_speeds(seed=seed, urdf_path=urdf), warm)
    out["bucket_speeds_warm"] = (b.build("bucket_speeds_warm", payload=no_payload(), seed=seed,
                                         description="calibration: bucket up/down at several speeds, oil warm"), warm)
    # slow up/down pairs with a test weight: a second pressure level for the friction plane
    # (fig. 4.11 needs different seal loads; the speeds alone hardly change this plant's pressures)
    b = S.ScenarioBuilder(m, {fb: 0.1, fk: 0.15})
    b.hold(2.0).move(0.015, **{fb: 0.7}).hold(1.5).move(0.015, **{fb: 0.1}).hold(1.5)
    b.move(0.05, **{fk: 0.45}).hold(1.5).move(0.015, **{fk: 0.85}).hold(1.5).move(0.015, **{fk: 0.45}).hold(1.0)
    out["loaded_slow"] = (b.build("loaded_slow", payload=known_weight(test_mass), seed=seed,
                                  description=f"calibration: slow boom and bucket up/down with {test_mass:.0f} kg"),
                          {"load_case": f"{test_mass:.0f}kg"})
    # the same slow boom pair with a heavy test weight: a third seal-load level, so the friction
    # plane's slope over the piston-side load (k1) is not traded against its constant (k3) and
    # holds up to the rated load
    heavy = heavy_test_weight(m)
    b = S.ScenarioBuilder(m, {fb: 0.1, fk: 0.15})
    b.hold(2.0).move(0.015, **{fb: 0.7}).hold(1.5).move(0.015, **{fb: 0.1}).hold(1.0)
    out["loaded_slow_heavy"] = (b.build("loaded_slow_heavy", payload=known_weight(heavy), seed=seed,
                                        description=f"calibration: slow boom up/down with {heavy:.0f} kg"),
                                {"load_case": f"{heavy:.0f}kg"})
    for mass in common_payloads(m):
        b = S.ScenarioBuilder(m, {fb: 0.1, fk: 0.13})
        b.hold(2.0).move(0.05, **{fb: 0.7}).hold(1.0)
        pay = known_weight(mass) if mass > 0 else no_payload()
        out[f"common_{mass:.0f}kg"] = (b.build(f"common_{mass:.0f}kg", payload=pay, seed=seed,
                                               description=f"common system: lift with {mass:.0f} kg"),
                                       {"known_payload": mass})
    return out


def _ramp_name(deg: float) -> str:
    return f"imu_ramp{deg:+.0f}"


def _simulate_one(args) -> tuple[str, float]:
    name, seed, work, machine = args
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    sc, notes = _scenarios(seed, machine)[name]
    eff = S.resolve_effects("realistic")
    if "oil_temperature" in notes:  # the operator ran this manoeuvre with the oil at that temperature
        eff = eff.enable(oil_temperature={"temperature": float(notes["oil_temperature"])})
    plant = Plant(machine, effects=eff, as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain, seed=seed)
    t0 = time.perf_counter()
    rec, truth = plant.run(sc, progress=False)
    rec.meta.update({"name": name, **{k: v for k, v in notes.items() if k != "windows"}})
    save_recording(rec, Path(work) / name)
    save_ground_truth(truth, Path(work) / name)
    (Path(work) / f"{name}.operator.json").write_text(json.dumps(notes))
    return name, time.perf_counter() - t0


def simulate_zero(work: Path, seed: int = 1, duration: float = 5.0, machine=None) -> None:
    """The sensors' zero reading: engine off, lines relieved (every chamber at 0 bar gauge).

    The plant has no depressurised state, so the operator's zero recording is the plant's own
    pressure sensors (same seed, same drawn errors) measuring 0 Pa.
    """
    from dynweisys.recording import Recording
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    plant = Plant(machine, effects=S.resolve_effects("realistic"), seed=seed)
    t = np.arange(0.0, duration, 0.001)
    t_out = np.arange(0.0, duration - 0.05, 0.01)
    ch = {k: s.measure(t, np.zeros_like(t), t_out=t_out) for k, s in plant.pressure_sensors.items()}
    save_recording(Recording(t_out, ch, meta={"name": "pressure_zero", "sample_rate": 100.0}), work / "pressure_zero")
    # the same relieved lines at a known pressure (hand pump + reference gauge): a negative zero
    # offset is clipped at 0 bar by the sensors' range, not at REFERENCE_PRESSURE
    ch = {k: s.measure(t, np.full_like(t, REFERENCE_PRESSURE), t_out=t_out) for k, s in plant.pressure_sensors.items()}
    save_recording(Recording(t_out, ch, meta={"name": "pressure_ref", "sample_rate": 100.0,
                                              "reference_pressure": REFERENCE_PRESSURE}), work / "pressure_ref")
    # near working pressure: the true pressure is the gauge reading's, up to the gauge's own error
    gauge = np.random.default_rng([seed, 98]).normal(0.0, REFERENCE_GAUGE_SIGMA)
    p_true = REFERENCE_PRESSURE_HIGH * (1.0 + gauge)
    ch = {k: s.measure(t, np.full_like(t, p_true), t_out=t_out) for k, s in plant.pressure_sensors.items()}
    save_recording(Recording(t_out, ch, meta={"name": "pressure_ref_high", "sample_rate": 100.0,
                                              "reference_pressure": REFERENCE_PRESSURE_HIGH}), work / "pressure_ref_high")


def bench_name(deg: float) -> str:
    return f"imu_bench_{deg:03.0f}"


def simulate_bench(work: Path, seed: int = 1, machine=None, effects=None) -> None:
    """The IMU units off their brackets on a dividing head (thesis 3.6), one recording per angle.

    The plant has no bench, so the operator's bench recordings are the plant's own IMU units (same
    seed: the same drawn biases, scales and noise levels) measuring gravity at rest in the
    fixture's axes: f = g (sin θ, 0, cos θ) at the fixture's true angle (nominal + its error). The
    mounting misalignment belongs to the bracket on the machine, not to the unit, so the bench
    sees none.
    """
    from dataclasses import replace

    from dynweisys.recording import Recording
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.sensors import ImuSensor

    plant = Plant(machine, effects=effects if effects is not None else S.resolve_effects("realistic"), seed=seed)
    rng = np.random.default_rng([seed, 97])
    t = np.arange(0.0, BENCH_DURATION, 0.001)
    units = {n: ImuSensor(imu.spec, replace(imu.params, misalignment=(0.0, 0.0, 0.0)), np.random.default_rng([seed, 96, k]))
             for k, (n, imu) in enumerate(plant.imus.items())}
    for deg in BENCH_ANGLES_DEG:
        th = math.radians(deg + rng.normal(0.0, BENCH_ANGLE_SIGMA_DEG))
        f = np.tile([GRAVITY * math.sin(th), 0.0, GRAVITY * math.cos(th)], (t.size, 1))
        ch, t_out = {}, None
        for n, unit in units.items():
            out = unit.measure(t, f, np.zeros_like(f))
            t_out = out.pop("t")
            ch.update({f"{n.lower()}_{k}": v for k, v in out.items() if k != "dgy"})
        save_recording(Recording(t_out, ch, meta={"name": bench_name(deg), "sample_rate": 100.0,
                                                  "bench_angle": math.radians(deg)}), work / bench_name(deg))


def simulate(work: Path, seed: int = 1, jobs: int = 2, reuse: bool = False, machine=None) -> None:
    """Run the calibration manoeuvres on the plant (realistic effects) into ``work``."""
    work.mkdir(parents=True, exist_ok=True)
    machine = str(_urdf(machine))
    if not (reuse and all((work / f"{n}.csv").is_file() for n in ("pressure_zero", "pressure_ref", "pressure_ref_high"))):
        simulate_zero(work, seed, machine=machine)
    if not (reuse and all((work / f"{bench_name(d)}.csv").is_file() for d in BENCH_ANGLES_DEG)):
        simulate_bench(work, seed, machine=machine)
    todo = [n for n in _scenarios(seed, machine) if not (reuse and (work / f"{n}.csv").is_file())]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as ex:
        for name, wall in ex.map(_simulate_one, [(n, seed, str(work), machine) for n in todo]):
            print(f"simulated {name} in {wall:.0f} s", flush=True)


# ------------------------------------------------------------------------------------ calibration
def static_pose_recordings(work: Path, lm: LoaderModel, seed: int = 1) -> list:
    """Cut the pose recordings into one static recording per pose, with what the operator knows:
    the end stops, the inclinometer reading of the chassis pitch in the first pose of each
    recording (level ground and each ramp), and in every pose a digital inclinometer laid on the
    boom (thesis 3.5: the boom is set against a level). The inclinometers are instruments: their
    readings are the true angles with a 0.05° (1 σ) error, drawn per reading, to the
    instrument's 0.01° resolution. Ramp recordings missing from ``work`` are skipped."""
    rng = np.random.default_rng([seed, 99])

    def inclinometer(x: float) -> float:
        return round(math.radians(round(math.degrees(x) + rng.normal(0.0, INCLINOMETER_SIGMA_DEG), 2)), 6)

    out = []
    sets = [("imu_poses", POSES)] + [(_ramp_name(d), RAMP_POSES) for d in RAMP_SLOPES_DEG]
    for name, poses in sets:
        if not (work / f"{name}.csv").is_file() and name != "imu_poses":
            continue
        rec = load_recording(work / name)
        notes = json.loads((work / f"{name}.operator.json").read_text())
        truth = load_ground_truth(work / name)  # the inclinometers (instruments)
        for k, ((t0, t1), (fb, fk)) in enumerate(zip(notes["windows"], poses, strict=True)):
            t1 = t1 - POSE_END_MARGIN
            r = rec.slice(t0, t1)
            pose = {}
            sel = (truth.time >= t0) & (truth.time <= t1)
            pitch = float(np.mean(truth["chassis_pitch"][sel]))
            pose["boom_pitch"] = inclinometer(pitch + float(np.mean(truth["phi_bm"][sel])))
            if k == 0:
                pose["tilt"] = inclinometer(pitch)
            if fb in (0.0, 1.0):
                pose["boom_stroke"] = "min" if fb == 0.0 else "max"
                if fk in (0.0, 1.0):
                    pose["bucket_stroke"] = "min" if fk == 0.0 else "max"
            label = f"imu_pose{k}" if name == "imu_poses" else f"{name}_pose{k}"
            r.meta.update({"name": label, "pose": pose})
            out.append(r)
    return out


def calibrate(work: Path, plots: Path | None = None, machine=None) -> dict:
    """Run the procedures on the recordings in ``work``; returns the fitted procedures."""
    lm = LoaderModel(_urdf(machine))
    rec = {n: load_recording(work / n) for n in ("boom_slow", "boom_speeds", "bucket_speeds", "boom_speeds_warm",
                                                 "bucket_speeds_warm", "loaded_slow", "loaded_slow_heavy")}
    for n in rec:
        rec[n].meta["name"] = n
    # The units' offsets and scales from the bench (3.6), then their mounting angles on the machine.
    # On the machine alone S2's z offset and z scale are one number (≈ 1 g along z in every pose)
    # and small offsets are limited by the inclinometer (g·0.05°); on level ground alone S2's
    # mounting angle and x offset are one number too (the ramps separate them).
    bench = ImuOutputCalibration(machine=lm).fit([load_recording(work / bench_name(d)) for d in BENCH_ANGLES_DEG])
    imu = ImuCalibration(machine=lm, fit_scale=IMU_FIT_SCALE, output=bench).fit(static_pose_recordings(work, lm))
    corr = imu.corrections_
    po = PressureOffsetCalibration(machine=lm).fit([load_recording(work / n)
                                                    for n in ("pressure_zero", "pressure_ref", "pressure_ref_high")])
    off = po.corrections_  # zero offsets and span errors
    # the sensors' range floor (a cavitating rod chamber reads 0 bar): from the relieved lines and
    # the loaded movements, taken by every later step with the zero offsets
    cav = CavitationCalibration(machine=lm).fit([load_recording(work / "pressure_zero"), rec["loaded_slow"],
                                                 rec["loaded_slow_heavy"], rec["boom_speeds"]])
    if np.isfinite(cav.pressure_floor_):
        off = {**off, "range_floor": cav.pressure_floor_, "cavitation_pressure": cav.cavitation_pressure_}
    # the line drop of both functions, each from its own speed runs (the bucket's matters on the
    # wheel loader: ≈ 5 kN at 70 mm/s, which the friction fit took for friction, R² 0.49), cold and
    # warm: the viscosity's change separates the drop from the viscous seal friction
    ld_fns = tuple(lm.functions[:2])
    speed_runs = [rec["boom_speeds"], rec["bucket_speeds"], rec["boom_speeds_warm"], rec["bucket_speeds_warm"]]
    ld = LineDropCalibration(machine=lm, imu_corrections=corr, pressure_offsets=off, function=ld_fns).fit(speed_runs)
    moves = [rec["boom_speeds"], rec["bucket_speeds"], rec["loaded_slow"], rec["loaded_slow_heavy"]]
    fr = FrictionCalibration(machine=lm, imu_corrections=corr, line_drop=ld.line_drop_, pressure_offsets=off).fit(moves)
    ld = LineDropCalibration(machine=lm, imu_corrections=corr, friction=fr.coefficients_,
                             pressure_offsets=off, function=ld_fns).fit(speed_runs)
    fr = FrictionCalibration(machine=lm, imu_corrections=corr, line_drop=ld.line_drop_, pressure_offsets=off).fit(moves)
    # friction compensated before the up/down mean: this plant's friction differs by ≈ 2.9 kN
    # between boom up and down, which the thesis' plain mean (4.6.4) does not cancel
    # (compare_with_truth reports both variants)
    red = ReducedModelCalibration(machine=lm, imu_corrections=corr, friction=fr.coefficients_,
                                  line_drop=ld.line_drop_, pressure_offsets=off).fit(rec["boom_slow"])
    payloads = common_payloads(lm.spec)
    commons = [load_recording(work / f"common_{m:.0f}kg") for m in payloads]
    s_bm, s_bu = common_strokes(lm.spec)
    com = CommonSystemCalibration(machine=lm, stroke_boom=s_bm, stroke_bucket=s_bu,  # thesis A.7
                                 imu_corrections=corr, pressure_offsets=off).fit(
        commons, payloads=list(payloads))
    procs = {"pressure_offsets": po, "cavitation": cav, "imu_output": bench, "imu": imu, "line_drop": ld, "friction": fr, "reduced_model": red, "common_system": com}
    # time alignment (2.5) last: it weighs the empty speed runs with the record of the steps above
    partial = build_record(lm.spec.name, procs.values())
    procs["time_lag"] = TimeLagCalibration(machine=lm, payload=0.0, calibration=partial).fit([rec["boom_speeds"]])
    if plots is not None:
        for k, p in procs.items():
            p.plot(plots / f"{k}.png")
    return procs


# ------------------------------------------------------------------------------------ evaluation
def _oil_masses(truth, machine=None) -> dict[str, float]:
    """Oil in each cylinder [kg] at the recording's mean strokes, as the plant (realistic
    effects, ``oil_mass``) adds it to the cylinder barrels (thesis 4.5.2.2)."""
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    eff = S.resolve_effects("realistic")
    if not eff.oil_mass.enabled:
        return {}
    plant = Plant(str(_urdf(machine)), effects=eff, seed=1)
    out = {}
    for f, h in plant.hyd.items():
        names = [c.name for c in plant.machine.cylinders if c.function == f]
        strokes = np.array([float(np.mean(truth[f"stroke_{n}"])) for n in names])
        oil = h.oil_mass(strokes) * (eff.oil_mass.density / h.params.oil.density)
        out.update({n: float(m) for n, m in zip(names, oil, strict=True)})
    return out


def _as_built_urdf(meta: dict, path: Path, machine=None, oil: dict[str, float] | None = None) -> Path:
    """The plant's as-built machine description (link masses, CoGs, valve) from the truth meta;
    with ``oil`` (cylinder → kg, :func:`_oil_masses`) the oil added to each cylinder's barrel."""
    import xml.etree.ElementTree as ET

    urdf = _urdf(machine)
    spec = read_machine_spec(urdf)
    tree = ET.parse(urdf)
    boom_link = next(j.find("child").get("link") for j in tree.getroot().iter("joint") if j.get("name") == spec.j1)
    draw = meta["as_built_draw"]
    for link in tree.getroot().iter("link"):
        d = draw["links"].get(link.get("name"))
        inert = link.find("inertial")
        if d is None or inert is None:
            continue
        m_el, o_el = inert.find("mass"), inert.find("origin")
        m = float(m_el.get("value")) * d["mass_factor"]
        xyz = np.array([float(v) for v in o_el.get("xyz").split()]) + np.array(d["cog_offset"])
        if link.get("name") == boom_link and "valve" in draw:
            mv, pv = draw["valve"]["mass"], np.array(draw["valve"]["position_k3"])
            xyz = (m * xyz + mv * pv) / (m + mv)
            m += mv
        m_el.set("value", f"{m:.12g}")
        o_el.set("xyz", " ".join(f"{v:.12g}" for v in xyz))
    if oil:
        barrel = {j.get("name"): j.find("parent").get("link") for j in tree.getroot().iter("joint")}
        links = {lk.get("name"): lk for lk in tree.getroot().iter("link")}
        for c in spec.cylinders:
            if c.name in oil:
                m_el = links[barrel[c.joint]].find("inertial").find("mass")
                m_el.set("value", f"{float(m_el.get('value')) + oil[c.name]:.12g}")
    tree.write(path)
    return path


def true_merged_cog(work: Path, name: str, machine=None, oil: bool = True) -> tuple[np.ndarray, LoaderModel]:
    """The plant's merged CoG r_cogSum (K3) over a recording, the mean over its poses (every
    200th sample), and the as-built model it comes from: the as-built bodies, with ``oil`` the
    oil in the cylinders as well (for the evaluation; not part of the calibration)."""
    urdf = _urdf(machine)
    tr = load_ground_truth(work / name)
    label = "with_oil" if oil else "rigid"
    lm = LoaderModel(_as_built_urdf(tr.meta, work / f"as_built_{name}_{label}.urdf", urdf,
                                    oil=_oil_masses(tr, urdf) if oil else None))
    idx = np.arange(0, len(tr), 200)
    return np.mean([lm.reduced_model(tr["phi_bm"][i], tr["phi_4"][i]).r_cog_sum for i in idx], axis=0), lm


def line_drop_rows(work: Path, ld, spec: MachineSpec) -> list[dict]:
    """Per fast boom lift: the fitted line drop alone (``dp_b_fit``, at the lift's oil temperature),
    eq. A.26's Δp_B (``dp_b_a26``: drop plus the viscous seal friction's share) and the plant's true
    Δp_B (chamber − sensor) in the recording at that temperature; ``seal_viscous`` fitted and true
    [N s/m, per function]."""
    fb = spec.functions[0]
    e = ld.per_function_[fb]
    cyl = spec.cylinders_of(fb)
    truth = {}
    for name in ("boom_speeds", "boom_speeds_warm"):
        if (work / f"{name}.csv").is_file():
            truth[float(np.mean(load_recording(work / name).channels["oil_temp"]))] = load_ground_truth(work / name)
    rows = []
    for vf, temp, line, a26 in zip(e.speeds_, e.temperatures_, e.report_["dp_b_line"], e.dp_b_, strict=True):
        key = min(truth, key=lambda k: abs(k - temp))
        tr = truth[key]
        v = tr[f"stroke_rate_{cyl[0].name}"]
        dpb = tr[f"p_{fb}_b_chamber"] - tr[f"p_{fb}_b_sensor_true"]
        sel = np.abs(v - vf) < 0.05 * vf  # the runs are 60 and 70 mm/s on the wheel loader
        rows.append({"speed": float(vf), "temperature": float(temp), "dp_b_fit": float(line), "dp_b_a26": float(a26),
                     "dp_b_true": float(np.median(dpb[sel])),
                     "seal_viscous_fit": float(ld.line_drop_.seal_viscous.get(fb, 0.0)),
                     "seal_viscous_true": float(tr.meta["effects_used"]["seal_friction"]["viscous"]) * len(cyl)})
    return rows


def compare_with_truth(work: Path, procs: dict, machine=None) -> dict:
    """Fitted values against the plant's truth (for the report; not part of the calibration)."""
    out = {}
    urdf = _urdf(machine)
    tr = load_ground_truth(work / "boom_slow")
    red = procs["reduced_model"]
    # the plant's merged CoG: its as-built bodies with the oil in the cylinders (the plant carries
    # it, ≈ 8 kg on the reference loader: 10 mm of m_Sum·r_cogSum); the rigid bodies alone as well
    for label, oil in (("rigid", False), ("with_oil", True)):
        r_t, lm_t = true_merged_cog(work, "boom_slow", urdf, oil=oil)
        err = float(1e3 * np.linalg.norm(red.m_sum_ * red.r_cog_sum_ - lm_t.m_sum * r_t) / lm_t.m_sum)
        out[f"m_r_error_mm_{label}"] = err
        if label == "with_oil":
            lm_true, r_true = lm_t, r_t
            out["m_sum_true"] = lm_t.m_sum
            out["r_cog_sum_true"] = r_t.tolist()
            out["m_r_error_mm"] = err
    out["r_cog_sum_fit"] = red.r_cog_sum_.tolist()
    lm = LoaderModel(urdf)
    slow = load_recording(work / "boom_slow")
    corr = procs["imu"].corrections_
    fc = procs["friction"].coefficients_
    off = procs["pressure_offsets"].offsets_
    for label, kw in (("weighed_uncompensated", {"imu_corrections": corr, "pressure_offsets": off}),
                      ("weighed_compensated", {"friction": fc, "imu_corrections": corr, "pressure_offsets": off}),
                      ("weighed_compensated_no_zero", {"friction": fc, "imu_corrections": corr}),
                      ("weighed_compensated_nominal_imu", {"friction": fc, "pressure_offsets": off})):
        e = ReducedModelCalibration(machine=lm, m_sum=lm_true.m_sum, line_drop=procs["line_drop"].line_drop_,
                                    **kw).fit(slow)
        out[f"r_error_mm_{label}"] = float(1e3 * np.linalg.norm(e.r_cog_sum_ - r_true))
    imu_true = tr.meta["imu_params"]
    spec = lm.spec
    out["imu"] = {}
    for s in spec.imus:
        c = procs["imu"].corrections_[s.name]
        p = imu_true[s.name]
        out["imu"][s.name] = {"mount_error_deg": math.degrees(c.mount_angle - (s.mount_angle + p["misalignment"][1])),
                              "offset_fit": [c.offset[0], c.offset[2]],
                              "offset_true": [p["accel_bias"][0], p["accel_bias"][2]],
                              "scale_fit": [c.scale[0], c.scale[2]],
                              "scale_true": [1 / (1 + p["accel_scale"][0]), 1 / (1 + p["accel_scale"][2])]}
    tr2 = load_ground_truth(work / "boom_speeds")
    out["line_drop"] = line_drop_rows(work, procs["line_drop"], spec)
    out["friction"] = {"k": procs["friction"].coefficients_.to_dict(), "r2": procs["friction"].report_["r2"]}
    out["common_system"] = {"a": procs["common_system"].a_, "b": procs["common_system"].b_}
    out["pressure_offsets"] = {"fit": procs["pressure_offsets"].offsets_,
                               "true": {k: v["offset"] for k, v in tr.meta["pressure_sensor_params"].items()},
                               "gain_fit": procs["pressure_offsets"].gains_,
                               "gain_true": {k: v["gain_error"] for k, v in tr.meta["pressure_sensor_params"].items()}}
    if "time_lag" in procs:
        tl = procs["time_lag"]
        imu_delay = np.mean([p.get("delay", 0.0) for p in tr2.meta["imu_params"].values()])
        p_delay = np.mean([p.get("delay", 0.0) for p in tr2.meta["pressure_sensor_params"].values()])
        out["time_lag"] = {"delay_fit": tl.delay_, "imu_minus_pressure_delay_true": float(imu_delay - p_delay),
                           "spread_at_best_kg": tl.report_["spread_at_best_kg"],
                           "spread_at_zero_kg": tl.report_["spread_at_zero_kg"]}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machine", default=None, help="machine description (URDF); default the reference loader")
    ap.add_argument("--out", default=None, help="calibration record; default calibration/<machine name>.toml")
    ap.add_argument("--work", default=None, help="recordings; default /tmp/<machine name>_calibration")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--reuse", action="store_true", help="reuse recordings already in --work")
    ap.add_argument("--no-compare", action="store_true")
    a = ap.parse_args(argv)
    urdf = _urdf(a.machine)
    spec = read_machine_spec(urdf)
    out = Path(a.out) if a.out is not None else Path("calibration") / f"{spec.name}.toml"
    work = Path(a.work) if a.work is not None else Path("/tmp") / f"{spec.name}_calibration"
    simulate(work, a.seed, a.jobs, a.reuse, machine=urdf)
    procs = calibrate(work, plots=work, machine=urdf)
    what = "Reference calibration of the simulated JD 683 NSL" if urdf.resolve() == reference_urdf().resolve() \
        else f"Calibration of the simulated {spec.name} ({urdf.name})"
    notes = (f"{what} (dynweisys.sim, realistic effects, as-built perturbation, seed {a.seed}; test weight "
             f"{known_test_weight(spec):.0f} kg); made by scripts/make_reference_calibration.py")
    record = build_record(spec.name, procs.values(), notes=notes)
    out.parent.mkdir(parents=True, exist_ok=True)
    record.to_toml(out)
    print(f"wrote {out}")
    for k, p in procs.items():
        print(k, {n: v for n, v in p.to_entry().values.items()}, "warnings:", p.report_["warnings"])
    if not a.no_compare:
        print(json.dumps(compare_with_truth(work, procs, urdf), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
