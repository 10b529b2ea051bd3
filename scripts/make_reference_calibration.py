"""Make the reference calibration record ``calibration/jd683_nsl.toml`` from simulated manoeuvres.

The plant (:mod:`dynweisys.sim`) plays "the real machine" with every realistic effect and the
as-built perturbation on and sensor noise on; this script is the operator: it drives the
calibration manoeuvres, notes what it knows about them (poses at the end stops, the machine
levelled and measured with an inclinometer in the first pose, the known test weights), and runs
the calibration procedures of :mod:`dynweisys.calibration.procedures` on the *recordings only*.
The procedures never see the plant or its ground truth; :func:`compare_with_truth` (an
evaluation, printed at the end) does.

Order (each step uses the previous ones): pressure-sensor zero (depressurised lines) → IMU (3.5,
3.6) → line drop without friction (A.8) →
friction with that line drop (4.1.2.2; empty movements at four speeds plus slow up/down pairs with
a 1024-kg test weight, the second seal-load level that separates k1..k3) → line drop with that
friction → friction again → reduced model with friction and line drop compensated (4.6.2–4.6.4)
→ common system (A.7).

Usage::

    python scripts/make_reference_calibration.py [--out calibration/jd683_nsl.toml]
        [--work /tmp/jd683_calibration] [--seed 1] [--jobs 2] [--reuse]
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
    CommonSystemCalibration,
    FrictionCalibration,
    ImuCalibration,
    LineDropCalibration,
    PressureOffsetCalibration,
    ReducedModelCalibration,
    build_record,
)
from dynweisys.machine import read_machine_spec, reference_urdf
from dynweisys.model import LoaderModel
from dynweisys.recording import load_ground_truth, load_recording, save_ground_truth, save_recording

#: Known test weights of the common-system calibration [kg] (thesis A.7: 0 and 1024 kg).
COMMON_PAYLOADS = (0.0, 1024.0)
#: Test weight of the loaded friction movements [kg].
FRICTION_PAYLOAD = 1024.0
#: Static poses (boom, bucket) as fractions of the stroke range; 0/1 are the end stops (margin 0).
POSES = ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0), (0.3, 0.3), (0.5, 0.7), (0.7, 0.4),
         (0.4, 0.9), (0.6, 0.1))
DWELL = 4.0  # [s] per static pose
SETTLE = 1.5  # [s] left out after arriving at a pose


# ------------------------------------------------------------------------------------ manoeuvres
def _scenarios(seed: int) -> dict:
    """The calibration manoeuvres: name → (Scenario, extra operator notes)."""
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.mechanics import known_weight, no_payload

    m = read_machine_spec(reference_urdf())
    fb, fk = m.functions[0], m.functions[1]
    out = {}
    # static poses for the IMUs; the cylinders go onto their end stops (margin 0)
    b = S.ScenarioBuilder(m, {fb: POSES[0][0], fk: POSES[0][1]}, margin=0.0)
    windows = []
    b.hold(DWELL)
    windows.append((b.t - DWELL + SETTLE, b.t))
    for pb, pk in POSES[1:]:
        b.move(0.06, **{fb: pb, fk: pk}).hold(DWELL)
        windows.append((b.t - DWELL + SETTLE, b.t))
    out["imu_poses"] = (b.build("imu_poses", payload=no_payload(), seed=seed,
                                description="calibration: static poses incl. end stops"), {"windows": windows})
    out["boom_slow"] = (S.calibration_slow_boom(seed=seed), {})
    out["boom_speeds"] = (S.calibration_speeds(seed=seed), {})
    b = S.ScenarioBuilder(m, {fb: 0.45, fk: 0.15})
    b.hold(2.0)
    for v in (0.015, 0.03, 0.06, 0.10):
        b.move(v, **{fk: 0.85}).hold(1.5).move(v, **{fk: 0.15}).hold(1.5)
    out["bucket_speeds"] = (b.build("bucket_speeds", payload=no_payload(), seed=seed,
                                    description="calibration: bucket up/down at several speeds"), {})
    # slow up/down pairs with a test weight: a second pressure level for the friction plane
    # (fig. 4.11 needs different seal loads; the speeds alone hardly change this plant's pressures)
    b = S.ScenarioBuilder(m, {fb: 0.1, fk: 0.15})
    b.hold(2.0).move(0.015, **{fb: 0.7}).hold(1.5).move(0.015, **{fb: 0.1}).hold(1.5)
    b.move(0.05, **{fk: 0.45}).hold(1.5).move(0.015, **{fk: 0.85}).hold(1.5).move(0.015, **{fk: 0.45}).hold(1.0)
    out["loaded_slow"] = (b.build("loaded_slow", payload=known_weight(FRICTION_PAYLOAD), seed=seed,
                                  description=f"calibration: slow boom and bucket up/down with {FRICTION_PAYLOAD:.0f} kg"),
                          {"load_case": f"{FRICTION_PAYLOAD:.0f}kg"})
    for mass in COMMON_PAYLOADS:
        b = S.ScenarioBuilder(m, {fb: 0.1, fk: 0.13})
        b.hold(2.0).move(0.05, **{fb: 0.7}).hold(1.0)
        pay = known_weight(mass) if mass > 0 else no_payload()
        out[f"common_{mass:.0f}kg"] = (b.build(f"common_{mass:.0f}kg", payload=pay, seed=seed,
                                               description=f"common system: lift with {mass:.0f} kg"),
                                       {"known_payload": mass})
    return out


def _simulate_one(args) -> tuple[str, float]:
    name, seed, work = args
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    sc, notes = _scenarios(seed)[name]
    eff = S.resolve_effects("realistic")
    plant = Plant(None, effects=eff, as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain, seed=seed)
    t0 = time.perf_counter()
    rec, truth = plant.run(sc, progress=False)
    rec.meta.update({"name": name, **{k: v for k, v in notes.items() if k != "windows"}})
    save_recording(rec, Path(work) / name)
    save_ground_truth(truth, Path(work) / name)
    (Path(work) / f"{name}.operator.json").write_text(json.dumps(notes))
    return name, time.perf_counter() - t0


def simulate_zero(work: Path, seed: int = 1, duration: float = 5.0) -> None:
    """The sensors' zero reading: engine off, lines relieved (every chamber at 0 bar gauge).

    The plant has no depressurised state, so the operator's zero recording is the plant's own
    pressure sensors (same seed, same drawn errors) measuring 0 Pa.
    """
    from dynweisys.recording import Recording
    from dynweisys.sim import scenarios as S
    from dynweisys.sim.plant import Plant

    plant = Plant(None, effects=S.resolve_effects("realistic"), seed=seed)
    t = np.arange(0.0, duration, 0.001)
    t_out = np.arange(0.0, duration - 0.05, 0.01)
    ch = {k: s.measure(t, np.zeros_like(t), t_out=t_out) for k, s in plant.pressure_sensors.items()}
    save_recording(Recording(t_out, ch, meta={"name": "pressure_zero", "sample_rate": 100.0}), work / "pressure_zero")


def simulate(work: Path, seed: int = 1, jobs: int = 2, reuse: bool = False) -> None:
    """Run the calibration manoeuvres on the plant (realistic effects) into ``work``."""
    work.mkdir(parents=True, exist_ok=True)
    if not (reuse and (work / "pressure_zero.csv").is_file()):
        simulate_zero(work, seed)
    todo = [n for n in _scenarios(seed) if not (reuse and (work / f"{n}.csv").is_file())]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as ex:
        for name, wall in ex.map(_simulate_one, [(n, seed, str(work)) for n in todo]):
            print(f"simulated {name} in {wall:.0f} s", flush=True)


# ------------------------------------------------------------------------------------ calibration
def static_pose_recordings(work: Path, lm: LoaderModel) -> list:
    """Cut the pose recording into one static recording per pose, with what the operator knows:
    the end stops, and the inclinometer reading of the chassis pitch in the first pose."""
    rec = load_recording(work / "imu_poses")
    notes = json.loads((work / "imu_poses.operator.json").read_text())
    truth = load_ground_truth(work / "imu_poses")  # the inclinometer on the chassis (an instrument)
    out = []
    for k, ((t0, t1), (fb, fk)) in enumerate(zip(notes["windows"], POSES, strict=True)):
        r = rec.slice(t0, t1)
        pose = {}
        if k == 0:
            sel = (truth.time >= t0) & (truth.time <= t1)
            pose["tilt"] = round(float(np.mean(truth["chassis_pitch"][sel])), 4)  # 0.006° resolution
        if fb in (0.0, 1.0):
            pose["boom_stroke"] = "min" if fb == 0.0 else "max"
            if fk in (0.0, 1.0):
                pose["bucket_stroke"] = "min" if fk == 0.0 else "max"
        r.meta.update({"name": f"imu_pose{k}", "pose": pose})
        out.append(r)
    return out


def calibrate(work: Path, plots: Path | None = None) -> dict:
    """Run the procedures on the recordings in ``work``; returns the fitted procedures."""
    lm = LoaderModel()
    rec = {n: load_recording(work / n) for n in ("boom_slow", "boom_speeds", "bucket_speeds", "loaded_slow")}
    for n in rec:
        rec[n].meta["name"] = n
    # S4's static poses are not at rest on this plant (the tool carrier vibrates by 1.5-3° on its
    # linkage): S4 keeps its nominal mounting; the scale factors are not fitted (with the poses'
    # vibration they trade off against offsets and mounting angles and made φ_BM worse)
    imu = ImuCalibration(machine=lm, imus=("S2", "S3"), fit_scale=False).fit(static_pose_recordings(work, lm))
    corr = imu.corrections_
    po = PressureOffsetCalibration(machine=lm).fit(load_recording(work / "pressure_zero"))
    off = po.offsets_
    ld = LineDropCalibration(machine=lm, imu_corrections=corr, pressure_offsets=off).fit(rec["boom_speeds"])
    moves = [rec["boom_speeds"], rec["bucket_speeds"], rec["loaded_slow"]]
    fr = FrictionCalibration(machine=lm, imu_corrections=corr, line_drop=ld.line_drop_, pressure_offsets=off).fit(moves)
    ld = LineDropCalibration(machine=lm, imu_corrections=corr, friction=fr.coefficients_,
                             pressure_offsets=off).fit(rec["boom_speeds"])
    fr = FrictionCalibration(machine=lm, imu_corrections=corr, line_drop=ld.line_drop_, pressure_offsets=off).fit(moves)
    # friction compensated before the up/down mean: this plant's friction differs by ≈ 2.9 kN
    # between boom up and down, which the thesis' plain mean (4.6.4) does not cancel
    # (compare_with_truth reports both variants)
    red = ReducedModelCalibration(machine=lm, imu_corrections=corr, friction=fr.coefficients_,
                                  line_drop=ld.line_drop_, pressure_offsets=off).fit(rec["boom_slow"])
    commons = [load_recording(work / f"common_{m:.0f}kg") for m in COMMON_PAYLOADS]
    com = CommonSystemCalibration(machine=lm, stroke_boom=1.167, stroke_bucket=1.202,  # thesis A.7
                                 imu_corrections=corr, pressure_offsets=off).fit(
        commons, payloads=list(COMMON_PAYLOADS))
    procs = {"pressure_offsets": po, "imu": imu, "line_drop": ld, "friction": fr, "reduced_model": red, "common_system": com}
    if plots is not None:
        for k, p in procs.items():
            p.plot(plots / f"{k}.png")
    return procs


# ------------------------------------------------------------------------------------ evaluation
def _as_built_urdf(meta: dict, path: Path) -> Path:
    """The plant's as-built machine description (link masses, CoGs, valve) from the truth meta."""
    import xml.etree.ElementTree as ET

    tree = ET.parse(reference_urdf())
    draw = meta["as_built_draw"]
    for link in tree.getroot().iter("link"):
        d = draw["links"].get(link.get("name"))
        inert = link.find("inertial")
        if d is None or inert is None:
            continue
        m_el, o_el = inert.find("mass"), inert.find("origin")
        m = float(m_el.get("value")) * d["mass_factor"]
        xyz = np.array([float(v) for v in o_el.get("xyz").split()]) + np.array(d["cog_offset"])
        if link.get("name") == "boom" and "valve" in draw:
            mv, pv = draw["valve"]["mass"], np.array(draw["valve"]["position_k3"])
            xyz = (m * xyz + mv * pv) / (m + mv)
            m += mv
        m_el.set("value", f"{m:.12g}")
        o_el.set("xyz", " ".join(f"{v:.12g}" for v in xyz))
    tree.write(path)
    return path


def compare_with_truth(work: Path, procs: dict) -> dict:
    """Fitted values against the plant's truth (for the report; not part of the calibration)."""
    out = {}
    tr = load_ground_truth(work / "boom_slow")
    lm_true = LoaderModel(_as_built_urdf(tr.meta, work / "as_built.urdf"))
    idx = np.arange(0, len(tr), 200)
    r_true = np.mean([lm_true.reduced_model(tr["phi_bm"][i], tr["phi_4"][i]).r_cog_sum for i in idx], axis=0)
    red = procs["reduced_model"]
    out["m_sum_true"] = lm_true.m_sum
    out["r_cog_sum_true"] = r_true.tolist()
    out["r_cog_sum_fit"] = red.r_cog_sum_.tolist()
    out["m_r_error_mm"] = float(1e3 * np.linalg.norm(red.m_sum_ * red.r_cog_sum_ - lm_true.m_sum * r_true) / lm_true.m_sum)
    lm = LoaderModel()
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
    spec = read_machine_spec(reference_urdf())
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
    ld = procs["line_drop"]
    v = tr2["stroke_rate_boom_cyl_l"]
    dpb = tr2["p_boom_b_chamber"] - tr2["p_boom_b_sensor_true"]
    rows = []
    for vf, dpf in zip(ld.speeds_, ld.dp_b_, strict=True):
        sel = np.abs(v - vf) < 0.2 * vf
        rows.append({"speed": float(vf), "dp_b_fit": float(dpf), "dp_b_true": float(np.median(dpb[sel]))})
    out["line_drop"] = rows
    out["friction"] = {"k": procs["friction"].coefficients_.to_dict(), "r2": procs["friction"].report_["r2"]}
    out["common_system"] = {"a": procs["common_system"].a_, "b": procs["common_system"].b_}
    out["pressure_offsets"] = {"fit": procs["pressure_offsets"].offsets_,
                               "true": {k: v["offset"] for k, v in tr.meta["pressure_sensor_params"].items()}}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="calibration/jd683_nsl.toml")
    ap.add_argument("--work", default="/tmp/jd683_calibration")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--reuse", action="store_true", help="reuse recordings already in --work")
    ap.add_argument("--no-compare", action="store_true")
    a = ap.parse_args(argv)
    work = Path(a.work)
    simulate(work, a.seed, a.jobs, a.reuse)
    procs = calibrate(work, plots=work)
    notes = (f"Reference calibration of the simulated JD 683 NSL (dynweisys.sim, realistic effects, "
             f"as-built perturbation, seed {a.seed}); made by scripts/make_reference_calibration.py")
    record = build_record("jd683_nsl", procs.values(), notes=notes)
    record.to_toml(a.out)
    print(f"wrote {a.out}")
    for k, p in procs.items():
        print(k, {n: v for n, v in p.to_entry().values.items()}, "warnings:", p.report_["warnings"])
    if not a.no_compare:
        print(json.dumps(compare_with_truth(work, procs), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
