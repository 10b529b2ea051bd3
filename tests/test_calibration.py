"""Tests of the calibration procedures (dynweisys.calibration, thesis 3.5, 3.6, 4.1.2.2, 4.6, A.7, A.8).

The recordings come from a small quasi-static "machine" written here, independent of the
procedures: an as-built machine description (link masses ±3 %, CoGs ±20 mm, a 25-kg valve block
on the boom, seeded) whose closed-chain statics (``LoaderModel.static_equilibrium`` of the
*as-built* URDF) give the load force; the true friction (eq. 4.11 with known k1..k3), a return
line whose back pressure grows with the flow (fig. 4.7), a laminar line drop (A.19) and the IMUs
(specific force from the twice-differentiated IMU positions, mounting angle, offsets, scales,
white noise) are added on top. The procedures see only the recording and the *nominal* URDF and
are judged against the as-built truth.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from dynweisys import hydraulics as hy
from dynweisys.calibration.procedures import (
    PROCEDURES,
    CommonSystemCalibration,
    FrictionCalibration,
    ImuCalibration,
    LineDropCalibration,
    NotFittedError,
    ReducedModelCalibration,
    build_record,
    calibrate_main,
    friction_from_record,
    imu_corrections_from_record,
    line_drop_from_record,
)
from dynweisys.calibration.record import CalibrationRecord
from dynweisys.hydraulics import FrictionCoefficients, LineDrop
from dynweisys.machine import reference_urdf
from dynweisys.model import LoaderModel
from dynweisys.position import loader_geometry, rot_y
from dynweisys.recording import Recording, load_recording, save_recording
from dynweisys.static import StaticModel

G = 9.80665
DT = 0.01
TRUE_FRICTION = FrictionCoefficients(0.12, 0.07, 700.0)  # eq. 4.10 (per cylinder)
RETURN_RESISTANCE = 2.7e9  # back pressure per return flow [Pa s/m³]: ≈ 20 bar at 0.1 m/s boom (fig. 4.7)
LINE_RESISTANCE = 4.0e8  # sensor line [Pa s/m³] on the summed flow: Δp_B ≈ 3 bar at 0.1 m/s
TRUE_LINE_DROP = LineDrop(laminar={"boom": LINE_RESISTANCE, "bucket": LINE_RESISTANCE})
P0 = 3.0e5  # idle back pressure [Pa]
PRESSURE_NOISE = 0.1e5  # [Pa]
IMU_NOISE = 0.03  # [m/s²]


# ------------------------------------------------------------------------------------------------
# the as-built machine and the quasi-static recording generator (independent of the procedures)
# ------------------------------------------------------------------------------------------------
def _as_built_urdf(path, seed=7, valve_mass=25.0, valve_k3=(1.2, 0.0, 0.25)):
    tree = ET.parse(reference_urdf())
    rng = np.random.default_rng(seed)
    for link in tree.getroot().iter("link"):
        if link.get("name") == "chassis":
            continue
        inert = link.find("inertial")
        if inert is None:
            continue
        m_el, o_el = inert.find("mass"), inert.find("origin")
        m = float(m_el.get("value")) * (1 + rng.uniform(-0.03, 0.03))
        xyz = np.array([float(v) for v in o_el.get("xyz").split()]) + rng.uniform(-0.02, 0.02, 3) * [1, 0, 1]
        if link.get("name") == "boom" and valve_mass:
            xyz = (m * xyz + valve_mass * np.array(valve_k3)) / (m + valve_mass)
            m += valve_mass
        m_el.set("value", f"{m:.10g}")
        o_el.set("xyz", " ".join(f"{v:.10g}" for v in xyz))
    tree.write(path)
    return path


def _profile(s0, s1, speed, ramp=0.4):
    """Stroke samples from s0 to s1 with a trapezoidal velocity (ramp [s]) at ``speed`` [m/s]."""
    T = abs(s1 - s0) / speed + ramp
    t = np.arange(0.0, T + DT / 2, DT)
    v = np.clip(np.minimum(t, T - t) / ramp, 0.0, 1.0)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
    return s0 + (s1 - s0) * s / s[-1]


class Machine:
    """Quasi-static generator of recordings of the as-built loader."""

    def __init__(self, urdf, tilt=0.0, friction=TRUE_FRICTION, line_resistance=LINE_RESISTANCE,
                 imu_errors=None, seed=0, return_resistance=RETURN_RESISTANCE, pressure_offsets=None,
                 viscous=0.0, oil_temperature=None):
        self.lm = LoaderModel(urdf)
        self.viscous = viscous  # viscous seal friction per function [N s/m]
        self.oil_temperature = oil_temperature  # [K]: an ``oil_temp`` channel
        self.geo = loader_geometry(self.lm)
        self.tilt = tilt
        self.friction = friction
        self.line_resistance = line_resistance
        self.return_resistance = return_resistance
        self.pressure_offsets = pressure_offsets or {}
        self.imu_errors = imu_errors or {}
        self.rng = np.random.default_rng(seed)
        self.fns = self.lm.functions

    def strokes_path(self, start, moves, hold=1.0):
        """``moves``: list of (function, target, speed); holds of ``hold`` s in between."""
        cur = dict(start)
        path = {fn: [] for fn in self.fns}

        def add_hold(T):
            n = int(round(T / DT))
            for fn in self.fns:
                path[fn].append(np.full(n, cur[fn]))

        add_hold(hold)
        for fn, target, speed in moves:
            s = _profile(cur[fn], target, speed)
            for f in self.fns:
                path[f].append(s if f == fn else np.full(s.size, cur[f]))
            cur[fn] = target
            add_hold(hold)
        return {fn: np.concatenate(v) for fn, v in path.items()}

    def record(self, strokes, payload=0.0, payload_cog=(0.6, 0.0, 0.05), name="run", meta=None):
        n = strokes[self.fns[0]].size
        t = np.arange(n) * DT
        # angles and load forces at every 20th sample, splined in time (smooth, quasi-static)
        ic = np.unique(np.concatenate([np.arange(0, n, 20), [n - 1]]))
        ang = np.array([self.lm.angles_from_strokes(strokes[self.fns[0]][i], strokes[self.fns[1]][i]) for i in ic])
        g_k2 = rot_y(self.tilt).T @ np.array([0.0, 0.0, -G])
        fl = np.array([[self.lm.static_equilibrium(a, b, payload, payload_cog, g_k2)[fn] for fn in self.fns]
                       for a, b in ang])
        phi_bm = CubicSpline(t[ic], ang[:, 0])(t)
        phi_4 = CubicSpline(t[ic], ang[:, 1])(t)
        f_load = {fn: CubicSpline(t[ic], fl[:, k])(t) for k, fn in enumerate(self.fns)}
        ch = {}
        truth = {"phi_bm": phi_bm, "phi_4": phi_4}
        for fn in self.fns:
            cyl = self.lm.spec.cylinders_of(fn)
            a_a, a_b = sum(c.area_a for c in cyl), sum(c.area_b for c in cyl)
            v = np.gradient(strokes[fn], DT)
            pb = P0 + self.return_resistance * a_b * np.abs(v)
            pa = (f_load[fn] + pb * a_b) / a_a
            for _ in range(6):  # friction depends on the pressures (eq. 4.11): fixed point
                fr = (hy.function_friction_force(pa, pb, v, cyl, self.friction) if self.friction is not None
                      else np.zeros(n)) + self.viscous * v
                f_raw = f_load[fn] + fr
                pa = (f_raw + pb * a_b) / a_a
                low = pa < P0  # a pulling cylinder: the rod side carries
                pa = np.where(low, P0, pa)
                pb = np.where(low, (P0 * a_a - f_raw) / a_b, pb)
            pa_m = pa + self.line_resistance * a_a * v  # sensors upstream/downstream (A.22)
            pb_m = pb - self.line_resistance * a_b * v
            ch[f"p_{fn}_a"] = pa_m + self.rng.normal(0, PRESSURE_NOISE, n) + self.pressure_offsets.get(f"p_{fn}_a", 0.0)
            ch[f"p_{fn}_b"] = pb_m + self.rng.normal(0, PRESSURE_NOISE, n) + self.pressure_offsets.get(f"p_{fn}_b", 0.0)
            truth[f"friction_{fn}"] = fr
            truth[f"dp_b_{fn}"] = self.line_resistance * a_b * v
            truth[f"v_{fn}"] = v
        # IMUs: specific force from the positions' second derivative, in sensor axes
        rel = {"chassis": np.zeros(n), "boom": phi_bm, "tool_carrier": phi_bm + phi_4}
        r_j2 = np.array(self.geo.r_j2)
        for part, imu in self.geo.imus.items():
            r = np.array(imu.position)
            if part == "chassis":
                pos = np.tile(r, (n, 1))
            elif part == "boom":
                pos = np.einsum("nij,j->ni", rot_y(phi_bm), r)
            else:
                pos = np.einsum("nij,nj->ni", rot_y(phi_bm), r_j2 + np.einsum("nij,j->ni", rot_y(phi_4), r))
            acc = np.gradient(np.gradient(pos, DT, axis=0), DT, axis=0)
            f_k2 = acc - g_k2
            err = self.imu_errors.get(imu.name, {})
            mount = imu.mount_angle + err.get("mount", 0.0)
            # sensor axes: v_sensor = R_y(mount) R_part^T f_K2
            f_s = np.einsum("ij,njk,nk->ni", rot_y(mount), np.transpose(rot_y(rel[part]), (0, 2, 1)), f_k2)
            off = err.get("offset", (0.0, 0.0, 0.0))
            sc = err.get("scale", (1.0, 1.0, 1.0))
            raw = f_s / np.array(sc) + np.array(off) + self.rng.normal(0, IMU_NOISE, (n, 3))
            p = imu.prefix
            ch[f"{p}_ax"], ch[f"{p}_az"] = raw[:, 0], raw[:, 2]
            w = np.gradient(rel[part], DT)
            ch[f"{p}_gy"] = w + err.get("gyro_offset", 0.0) + self.rng.normal(0, 1e-3, n)
            ch[f"{p}_dgy"] = np.gradient(w, DT)
            if "gz" in imu.axes:
                ch[f"{p}_gz"] = self.rng.normal(0, 1e-3, n)
        if self.oil_temperature is not None:
            ch["oil_temp"] = np.full(n, float(self.oil_temperature))
        rec = Recording(t, ch, meta={"name": name, "sample_rate": 100.0, **(meta or {})})
        return rec, truth


# ------------------------------------------------------------------------------------------------
# fixtures: one as-built machine and its recordings per module
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def urdf(tmp_path_factory):
    return _as_built_urdf(tmp_path_factory.mktemp("asbuilt") / "jd683_asbuilt.urdf")


@pytest.fixture(scope="module")
def nominal():
    return LoaderModel()


BOOM_LO, BOOM_HI, BUCKET = 0.96, 1.44, 1.40


def _updown(machine, speed, name, lo=BOOM_LO, hi=BOOM_HI, bucket=BUCKET):
    s = machine.strokes_path({"boom": lo, "bucket": bucket}, [("boom", hi, speed), ("boom", lo, speed)])
    return machine.record(s, name=name)


@pytest.fixture(scope="module")
def slow_runs(urdf):
    """Slow empty boom up/down on level ground and tilted ±5° (4.6.3)."""
    out = {}
    for tilt in (0.0, math.radians(5.0), math.radians(-5.0)):
        m = Machine(urdf, tilt=tilt, seed=int(100 + math.degrees(tilt)))
        out[round(math.degrees(tilt))] = (m, *_updown(m, 0.025, f"boom_slow_tilt{math.degrees(tilt):+.0f}"))
    return out


def _true_cog(lm, truth):
    """Mean of the as-built merged CoG over the poses of the recording (it moves by a few cm, 4.6.6.1)."""
    idx = np.arange(0, truth["phi_bm"].size, 200)
    return np.mean([lm.reduced_model(truth["phi_bm"][i], truth["phi_4"][i]).r_cog_sum for i in idx], axis=0)


# ------------------------------------------------------------------------------------------------
# reduced model (4.6.2-4.6.5)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tilt_deg", [0, 5, -5])
def test_reduced_model_recovers_merged_cog(slow_runs, nominal, tilt_deg):
    machine, rec, truth = slow_runs[tilt_deg]
    m_true = machine.lm.m_sum  # the loader weighed (4.6.2)
    est = ReducedModelCalibration(machine=nominal, m_sum=m_true).fit(rec)
    r_true = _true_cog(machine.lm, truth)
    err = np.linalg.norm(est.r_cog_sum_ - r_true)
    # 30 mm: the bar; the merged CoG itself moves within ≈ 62 x 35 mm over the strokes (4.6.6.1)
    assert err < 0.030, (est.r_cog_sum_, r_true)
    assert abs(est.report_["tilt_mean"] - math.radians(tilt_deg)) < math.radians(0.3)
    assert est.report_["warnings"] == []
    # sensitivity of 4.6.5: m_Sum l_cogSum = const (eq. 4.56)
    assert est.l_sensitivity_["m_sum_plus_5pct"] == pytest.approx(est.l_cog_sum_ / 1.05)
    assert est.l_sensitivity_["m_sum_minus_5pct"] == pytest.approx(est.l_cog_sum_ / 0.95)


def test_reduced_model_nominal_mass_and_friction(slow_runs, nominal):
    """With m_Sum of the machine description only m_Sum·r_cogSum is right (eq. 4.56); up and
    down curves differ by the friction, their mean does not (4.6.4)."""
    machine, rec, truth = slow_runs[0]
    m_true = machine.lm.m_sum
    est = ReducedModelCalibration(machine=nominal).fit(rec)
    assert est.m_sum_ == pytest.approx(nominal.m_sum)
    r_true = _true_cog(machine.lm, truth)
    assert np.linalg.norm(est.m_sum_ * est.r_cog_sum_ - m_true * r_true) / m_true < 0.030
    c = est.curves_
    assert np.nanmean(c["up"] - c["down"]) < -500.0  # friction raises |TQ| going up (TQ_meas < 0)
    assert est.report_["residual_rms"] < 0.01 * est.t_max_
    # Θ_Sum: the box of eq. 4.47 / A.13 (339.98 kg m² for the nominal machine)
    assert est.theta_sum_ == pytest.approx(339.98, abs=0.01)


def test_pressure_offsets_matter_and_are_calibrated(urdf, nominal):
    """Sensor zero offsets (+0.35 / −0.69 bar, as drawn by the plant) bias m_Sum·r_cogSum by
    several cm; a recording of the depressurised lines gives them back (sensor zero)."""
    from dynweisys.calibration.procedures import PressureOffsetCalibration

    off = {"p_boom_a": 0.35e5, "p_boom_b": -0.69e5, "p_bucket_a": -0.44e5, "p_bucket_b": 0.07e5}
    m = Machine(urdf, seed=101, pressure_offsets=off)
    rec, truth = _updown(m, 0.025, "offsets")
    n = 300
    zero = Recording(np.arange(n) * DT, {k: v + m.rng.normal(0, PRESSURE_NOISE, n) for k, v in off.items()},
                     meta={"name": "depressurised"})
    po = PressureOffsetCalibration(machine=nominal).fit(zero)
    for k, v in off.items():
        assert po.offsets_[k] == pytest.approx(v, abs=3 * PRESSURE_NOISE / math.sqrt(n))
    r_true = _true_cog(m.lm, truth)
    raw = ReducedModelCalibration(machine=nominal, m_sum=m.lm.m_sum).fit(rec)
    cal = ReducedModelCalibration(machine=nominal, m_sum=m.lm.m_sum, pressure_offsets=po.offsets_).fit(rec)
    assert np.linalg.norm(raw.r_cog_sum_ - r_true) > 0.03
    assert np.linalg.norm(cal.r_cog_sum_ - r_true) < 0.03
    assert PressureOffsetCalibration(machine=nominal).fit(
        Recording(zero.time, {k: v + 3e5 for k, v in zero.channels.items()})).report_["warnings"]


def test_reduced_model_warnings(urdf, nominal):
    """Too fast, too short, end stroke: each gives a warning in the report (4.1.1, 4.6.4)."""
    m = Machine(urdf, seed=3)
    fast = _updown(m, 0.08, "fast", lo=1.0, hi=1.4)[0]
    rep = ReducedModelCalibration(machine=nominal).fit(fast).report_
    assert any("too fast" in w for w in rep["warnings"])
    assert not any("end stroke" in w or "too short" in w for w in rep["warnings"])
    # hits the end stop at the top, and a short movement before
    s = m.strokes_path({"boom": 1.0, "bucket": BUCKET}, [("boom", 1.03, 0.025), ("boom", 1.0, 0.025),
                                                          ("boom", 1.495, 0.06), ("boom", 1.0, 0.06)], hold=0.5)
    rep = ReducedModelCalibration(machine=nominal, max_speed=0.1).fit(m.record(s, name="endstop")[0]).report_
    assert any("end stroke" in w for w in rep["warnings"])
    assert any("too short" in w for w in rep["warnings"])
    assert not any("too fast" in w for w in rep["warnings"])
    with pytest.raises(ValueError, match="up and a boom down"):
        s = m.strokes_path({"boom": 1.0, "bucket": BUCKET}, [("boom", 1.3, 0.06)], hold=0.5)
        ReducedModelCalibration(machine=nominal).fit(m.record(s, name="uponly")[0])


def test_reduced_model_without_a_finite_down_sample_says_so(slow_runs, nominal):
    """A boom-down movement whose pressures are all NaN (a dead sensor there) gives a clear error,
    not NumPy's "zero-size array" from deep inside the fit."""
    rec = slow_runs[0][1]
    ch = dict(rec.channels)
    p = ch["p_boom_a"].copy()
    p[len(p) // 2:] = np.nan  # the down half of the up/down run
    ch["p_boom_a"] = p
    bad = Recording(rec.time, ch, meta=dict(rec.meta))
    with pytest.raises(ValueError, match="no finite torque sample in the boom down"):
        ReducedModelCalibration(machine=nominal).fit(bad)


# ------------------------------------------------------------------------------------------------
# friction (4.1.2.2)
# ------------------------------------------------------------------------------------------------
def _friction_runs(urdf, speeds, seed):
    m = Machine(urdf, seed=seed)
    recs, truths = [], []
    for k, v in enumerate(speeds):
        r, t = _updown(m, v, f"boom_{v * 1e3:.0f}mmps_{seed}", lo=1.10, hi=1.36)
        recs.append(r)
        truths.append(t)
        s = m.strokes_path({"boom": 1.2, "bucket": 1.30}, [("bucket", 1.56, v), ("bucket", 1.30, v)])
        r, t = m.record(s, name=f"bucket_{v * 1e3:.0f}mmps_{seed}")
        recs.append(r)
        truths.append(t)
        del k
    return recs, truths


@pytest.fixture(scope="module")
def friction_recordings(urdf):
    return _friction_runs(urdf, (0.02, 0.05, 0.10), seed=11)[0]


@pytest.fixture(scope="module")
def friction_fit(friction_recordings, nominal):
    """Fit with the line drop known (A.8 done first); without it the line drop counts as friction."""
    return FrictionCalibration(machine=nominal, line_drop=TRUE_LINE_DROP).fit(friction_recordings)


def test_friction_recovers_coefficients(friction_fit):
    est = friction_fit
    c = est.coefficients_
    assert est.report_["r2"] > 0.9
    # the friction at typical seal loads is recovered (the k's are correlated, their sum is not)
    for fp, fr in ((10e3, 1e3), (20e3, 3e3)):
        true = TRUE_FRICTION.k1 * fp + TRUE_FRICTION.k2 * fr + TRUE_FRICTION.k3
        assert c.k1 * fp + c.k2 * fr + c.k3 == pytest.approx(true, rel=0.10)


@pytest.fixture(scope="module")
def held_out(urdf):
    return _friction_runs(urdf, (0.03, 0.08), seed=12)


def test_friction_held_out(friction_fit, held_out):
    """≥ 80 % of the friction-force variance of other speeds explained (the issue's bar)."""
    recs, truths = held_out
    assert friction_fit.score(recs) >= 0.80


def test_friction_without_line_drop_absorbs_it(friction_recordings, held_out, nominal):
    """Uncorrected, the line drop looks like friction (same sign, grows with speed): the apparent
    friction is larger but still a good model of what the pressures show."""
    est = FrictionCalibration(machine=nominal).fit(friction_recordings)
    assert est.score(held_out[0]) >= 0.80
    assert est.report_["f_measured_mean"] > 1.2 * FrictionCalibration(
        machine=nominal, line_drop=TRUE_LINE_DROP).fit(friction_recordings).report_["f_measured_mean"]


def test_friction_needs_a_second_seal_load_level(urdf, nominal):
    """Without a return pressure that grows with the speed, every up/down pair only measures its
    mean friction: k1..k3 are not separable (warned). A slow pair with a test weight (its own
    meta['load_case']) adds a seal-load level and the plane is recovered (fig. 4.11)."""
    m = Machine(urdf, seed=13, line_resistance=0.0, return_resistance=0.0)
    empty = [_updown(m, v, f"flat_{v}", lo=1.10, hi=1.36)[0] for v in (0.02, 0.06)]
    s = m.strokes_path({"boom": 1.10, "bucket": BUCKET}, [("boom", 1.36, 0.02), ("boom", 1.10, 0.02)])
    loaded = m.record(s, payload=800.0, name="loaded", meta={"load_case": "800kg"})[0]
    est = FrictionCalibration(machine=nominal, functions=["boom"]).fit(empty)
    assert any("poorly separated" in w for w in est.report_["warnings"])
    est = FrictionCalibration(machine=nominal, functions=["boom"]).fit(empty + [loaded])
    assert not any("poorly separated" in w for w in est.report_["warnings"])
    c = est.coefficients_
    for fp in (15e3, 40e3):  # Σ over the two cylinders: k1 Σ F_sealPiston + 2 k3 (F_sealRod ≈ 0 here)
        true = TRUE_FRICTION.k1 * fp + TRUE_FRICTION.k2 * 2 * P0 * 7.07e-4 + 2 * TRUE_FRICTION.k3
        assert c.k1 * fp + c.k2 * 2 * P0 * 7.07e-4 + 2 * c.k3 == pytest.approx(true, rel=0.10)


# ------------------------------------------------------------------------------------------------
# line drop (A.8)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lifts(urdf):
    m = Machine(urdf, seed=21)
    recs = []
    for v in (0.02, 0.06, 0.12):
        s = m.strokes_path({"boom": 1.05, "bucket": BUCKET}, [("boom", 1.40, v)])
        recs.append(m.record(s, name=f"lift_{v * 1e3:.0f}")[0])
    return recs


@pytest.mark.parametrize("use_friction", [False, True])
def test_line_drop_within_10_percent(lifts, nominal, use_friction):
    recs = lifts
    est = LineDropCalibration(machine=nominal, friction=TRUE_FRICTION if use_friction else None).fit(recs)
    fitted = hy.line_pressure_drop(np.array(est.speeds_) * sum(c.area_b for c in nominal.spec.cylinders_of("boom")),
                                   est.line_drop_.laminar["boom"])
    for v_fit, dp_fit, dp_id in zip(est.speeds_, fitted, est.dp_b_, strict=True):
        dp_ref = LINE_RESISTANCE * sum(c.area_b for c in nominal.spec.cylinders_of("boom")) * v_fit
        # 10 % (the issue's bar) with the friction difference between the lifts removed; eq. A.26's
        # equal-friction assumption (A.24) costs ≈ 15 % here, where the return pressure and with
        # it the seal friction rise with the speed (fig. 4.7)
        tol = 0.10 if use_friction else 0.25
        assert dp_fit == pytest.approx(dp_ref, rel=tol)
        assert dp_id == pytest.approx(dp_ref, rel=tol)
    assert len(est.speeds_) == 2


def _viscosity(temperature_k):
    """VG 46 kinematic viscosity by the plant's own Walther implementation (not the estimator's)."""
    from dynweisys.sim.hydraulics import walther_viscosity

    return walther_viscosity(temperature_k)


VISCOUS_SEAL = 4000.0  # N s/m per function: the plant's 2000 N s/m per boom cylinder
COLD, WARM = 303.15, 323.15  # K
#: a short sensor line [Pa s/m³ at 50 °C]: the viscous friction is ≈ 20 % of what eq. A.26 sees cold
#: (the plant's share), not the 2.5 % of LINE_RESISTANCE
SHORT_LINE = 5.0e7


def _lifts_at(urdf, temperature, seed):
    """Slow/medium/fast lifts with a line of SHORT_LINE at 50 °C, the viscous seal friction and
    the oil at ``temperature``: R_lam ∝ η(T) (eq. A.19), the seal's c does not change."""
    r = SHORT_LINE * _viscosity(temperature) / _viscosity(WARM)
    m = Machine(urdf, seed=seed, line_resistance=r, viscous=VISCOUS_SEAL, oil_temperature=temperature)
    return [m.record(m.strokes_path({"boom": 1.05, "bucket": BUCKET}, [("boom", 1.40, v)]),
                     name=f"lift_{v * 1e3:.0f}_{temperature - 273.15:.0f}C")[0] for v in (0.02, 0.06, 0.12)], r


def test_line_drop_and_viscous_seal_friction_at_two_oil_temperatures(urdf, nominal, tmp_path):
    """Eq. A.26 sees line drop plus viscous seal friction (both ∝ v, neither depends on the
    pressures); a second oil temperature separates them, since only the drop scales with η(T).
    At one temperature the fitted drop is the sum (as before) and the report says so."""
    cold, r_cold = _lifts_at(urdf, COLD, 31)
    warm, r_warm = _lifts_at(urdf, WARM, 32)
    cyl = nominal.spec.cylinders_of("boom")
    a_a, a_b = sum(c.area_a for c in cyl), sum(c.area_b for c in cyl)
    est = LineDropCalibration(machine=nominal, friction=TRUE_FRICTION).fit(cold + warm)
    ld = est.line_drop_
    assert est.report_["separated"] and ld.temperature == pytest.approx(COLD, abs=0.01)
    assert ld.laminar["boom"] == pytest.approx(r_cold, rel=0.10)
    assert ld.resistance("boom", WARM) == pytest.approx(r_warm, rel=0.10)
    assert ld.seal_viscous["boom"] == pytest.approx(VISCOUS_SEAL, rel=0.20)
    assert sorted(set(np.round(est.temperatures_, 2))) == [COLD, WARM]
    # one temperature: the drop takes the viscous friction's share, c·v / (A_B (α² + 1)) per Δp_B
    one = LineDropCalibration(machine=nominal, friction=TRUE_FRICTION).fit(cold)
    lumped = r_cold + VISCOUS_SEAL / (a_b**2 * ((a_a / a_b) ** 2 + 1.0))
    assert not one.report_["separated"] and not one.line_drop_.seal_viscous
    assert one.line_drop_.laminar["boom"] == pytest.approx(lumped, rel=0.10)
    assert one.line_drop_.laminar["boom"] > 1.1 * r_cold  # the 20 % share, not the drop alone
    # the record round trip keeps the temperature, the oil and c
    rec = CalibrationRecord(machine="test")
    rec.add("line_drop", est.to_entry())
    back = line_drop_from_record(CalibrationRecord.from_toml(rec.to_toml(tmp_path / "m.toml")))
    assert back == ld


def test_static_model_scales_the_line_drop_with_the_oil_temperature(nominal):
    """StaticModel with a temperature-aware LineDrop: the chamber pressures at the calibration
    temperature, at a warmer one (drop × η(T)/η(T_ref)) and without a reading (as calibrated)."""
    ld = LineDrop(laminar={"boom": LINE_RESISTANCE}, seal_viscous={"boom": VISCOUS_SEAL}, temperature=COLD)
    sm = StaticModel(nominal, friction=None, line_drop=ld)
    cyl = nominal.spec.cylinders_of("boom")
    a_a = sum(c.area_a for c in cyl)
    p = {"boom_a": np.full(3, 100e5), "boom_b": np.full(3, 5e5), "bucket_a": np.full(3, 50e5),
         "bucket_b": np.full(3, 5e5)}
    v = {"boom": np.full(3, 0.1), "bucket": np.zeros(3)}
    r = sm.torques_batch(np.full(3, -0.2), np.full(3, 0.3), p, v, np.array([COLD, WARM, np.nan]))
    ratio = _viscosity(WARM) / _viscosity(COLD)
    dp_a = 100e5 - r.p_a["boom"]
    assert dp_a[0] == pytest.approx(LINE_RESISTANCE * a_a * 0.1, rel=1e-9)
    assert dp_a[1] == pytest.approx(LINE_RESISTANCE * a_a * 0.1 * ratio, rel=1e-9)
    assert dp_a[2] == pytest.approx(dp_a[0], rel=1e-12)
    assert r.f_friction["boom"] == pytest.approx(np.full(3, VISCOUS_SEAL * 0.1), rel=1e-12)


def test_line_drop_of_both_functions_in_one_entry(lifts, urdf, nominal):
    """function=("boom", "bucket"): each function identified on its own lifts (the bucket's speed
    runs), both resistances within 10 % of the machine's, one record entry with both that reads
    back to the same LineDrop."""
    m = Machine(urdf, seed=22)
    bucket = []
    for v in (0.02, 0.06, 0.12):
        s = m.strokes_path({"boom": 1.2, "bucket": 1.2}, [("bucket", 1.6, v)])
        bucket.append(m.record(s, name=f"bucket_lift_{v * 1e3:.0f}")[0])
    est = LineDropCalibration(machine=nominal, friction=TRUE_FRICTION, function=("boom", "bucket")).fit(lifts + bucket)
    for fn in ("boom", "bucket"):
        assert est.line_drop_.laminar[fn] == pytest.approx(LINE_RESISTANCE, rel=0.10), fn
        single = LineDropCalibration(machine=nominal, friction=TRUE_FRICTION, function=fn).fit(lifts + bucket)
        assert est.line_drop_.laminar[fn] == pytest.approx(single.line_drop_.laminar[fn], rel=1e-12), fn
    rec = CalibrationRecord("jd683_nsl")
    rec.add("line_drop", est.to_entry())
    assert line_drop_from_record(rec) == est.line_drop_
    assert {"boom_laminar", "bucket_laminar", "bucket_dp_b"} <= set(est.to_entry().values)


# ------------------------------------------------------------------------------------------------
# common system (A.7)
# ------------------------------------------------------------------------------------------------
def test_common_system_two_point(urdf, nominal):
    m = Machine(urdf, seed=31)
    recs = []
    for mass in (0.0, 1024.0, 500.0):
        s = m.strokes_path({"boom": 1.05, "bucket": 1.202}, [("boom", 1.30, 0.05)])
        recs.append(m.record(s, payload=mass, name=f"lift_{mass:.0f}kg", meta={"known_payload": mass})[0])
    est = CommonSystemCalibration(machine=nominal, stroke_boom=1.167, stroke_bucket=1.202).fit(recs[:2])
    assert est.a_ > 0
    assert est.predict(est.forces_[0]) == pytest.approx(0.0, abs=1e-6)
    # a third payload through the same position: linear in F_raw up to the friction's pressure term
    f3 = CommonSystemCalibration(machine=nominal).fit([recs[0], recs[2]]).forces_[1]
    assert float(est.predict(f3)) == pytest.approx(500.0, abs=15.0)
    assert est.report_["warnings"] == []


# ------------------------------------------------------------------------------------------------
# IMU (3.5, 3.6)
# ------------------------------------------------------------------------------------------------
IMU_ERRORS = {
    "S2": {"mount": math.radians(0.5), "offset": (0.10, 0.0, 0.05), "scale": (1.0, 1.0, 1.0)},
    "S3": {"mount": math.radians(0.8), "offset": (0.15, 0.0, -0.12), "scale": (1.01, 1.0, 0.99), "gyro_offset": 0.002},
    "S4": {"mount": math.radians(-0.6), "offset": (-0.20, 0.0, 0.10), "scale": (0.99, 1.0, 1.01)},
}


@pytest.fixture(scope="module")
def imu_fit(urdf, nominal):
    m = Machine(urdf, imu_errors=IMU_ERRORS, seed=41)
    poses = [({"boom": 0.915, "bucket": 1.135}, {"tilt": 0.0, "boom_stroke": "min", "bucket_stroke": "min"}),
             ({"boom": 0.915, "bucket": 1.665}, {"tilt": 0.0, "boom_stroke": "min", "bucket_stroke": "max"}),
             ({"boom": 1.495, "bucket": 1.135}, {"tilt": 0.0, "boom_stroke": "max", "bucket_stroke": "min"}),
             ({"boom": 1.495, "bucket": 1.665}, {"tilt": 0.0, "boom_stroke": "max", "bucket_stroke": "max"})]
    for sb in (1.05, 1.2, 1.35):
        for su in (1.2, 1.45, 1.6):
            poses.append(({"boom": sb, "bucket": su}, {"tilt": 0.0}))
    recs = []
    for k, (st, pose) in enumerate(poses):
        s = m.strokes_path(st, [], hold=3.0)
        recs.append(m.record(s, name=f"pose{k}", meta={"pose": pose})[0])
    return m, recs, ImuCalibration(machine=nominal).fit(recs)


def test_imu_mounting_and_offsets(imu_fit, nominal):
    m, recs, est = imu_fit
    geo = loader_geometry(nominal)
    nom = {i.name: i.mount_angle for i in geo.imus.values()}
    for name in ("S3", "S4"):
        c, err = est.corrections_[name], IMU_ERRORS[name]
        assert abs(c.mount_angle - (nom[name] + err["mount"])) < math.radians(0.2), name
        for j in (0, 2):
            assert abs(c.offset[j] - err["offset"][j]) <= 0.10 * abs(err["offset"][j]), (name, j, c.offset)
        assert est.determined_[name]["mount_angle"]
    assert est.corrections_["S3"].gyro_offset[1] == pytest.approx(0.002, abs=2e-4)
    # S2 only ever sees one orientation: its mount angle and x offset are not separable (a reading
    # shift g δ equals a mount error δ), but the corrected direction at rest is right
    c2 = est.corrections_["S2"]
    f_true = np.array([0.0, 0.0, G])  # level chassis
    err = IMU_ERRORS["S2"]
    raw = rot_y(nom["S2"] + err["mount"]) @ f_true / np.array(err["scale"]) + np.array(err["offset"])
    f = c2.specific_force(raw)
    assert abs(math.atan2(f[0], f[2])) < math.radians(0.05)
    assert not est.determined_["S2"]["offset_x"]
    assert any("S2" in w for w in est.report_["warnings"])
    assert est.report_["gravity_error_rms"] < 0.01


def test_imu_scale_the_poses_cannot_see_is_held_at_one(imu_fit, nominal):
    """S2 only ever sees the level chassis (≈ 0 g along x): its x scale is not determined, so it
    is held at exactly 1 with a warning instead of drifting within its prior (it drifted to 1.10
    on the reference plant and multiplied the chassis' driving accelerations)."""
    _, _, est = imu_fit
    assert est.corrections_["S2"].scale[0] == 1.0
    assert not est.determined_["S2"]["scale_x"]
    assert any("S2" in w and "scale_x" in w and "held at 1" in w for w in est.report_["warnings"])
    for name in ("S3", "S4"):  # their poses span the boom's and the bucket's angle ranges
        assert est.determined_[name]["scale_x"] and est.determined_[name]["scale_z"], name
        assert est.corrections_[name].scale[0] == pytest.approx(IMU_ERRORS[name]["scale"][0], abs=0.01)


def test_imu_posterior_is_finite_with_a_subset_of_imus(imu_fit, nominal):
    """Calibrating only some IMUs leaves pose angles no reading touches (φ_4 without S4) and
    fixed parameters in the problem; the posterior of the fitted ones is still finite (it was
    NaN for every parameter: the normal matrix was singular) and the bars still hold."""
    _, recs, _ = imu_fit
    est = ImuCalibration(machine=nominal, imus=("S2", "S3")).fit(recs)
    geo = loader_geometry(nominal)
    s3 = est.std_["S3"]
    assert all(np.isfinite(v) and v < 0.01 for v in s3.values()), s3
    assert est.determined_["S3"]["mount_angle"]
    c = est.corrections_["S3"]
    assert abs(c.mount_angle - (geo.imus["boom"].mount_angle + IMU_ERRORS["S3"]["mount"])) < math.radians(0.2)
    assert est.corrections_["S4"].scale == (1.0, 1.0, 1.0)
    assert not any(est.determined_["S4"].values())


def _bench_recordings(nominal, errors, angles_deg=(0, 45, 90, 135, 180, 225, 270, 315), seed=51):
    """The units on a dividing head (thesis 3.6): f = g (sin θ, 0, cos θ) in sensor axes, read
    through each unit's offset and scale (f_raw = f / scale + offset) with noise."""
    rng = np.random.default_rng(seed)
    geo = loader_geometry(nominal)
    out = []
    for deg in angles_deg:
        th = math.radians(deg)
        n = 300
        ch = {}
        for imu in geo.imus.values():
            err = errors.get(imu.name, {})
            f = np.array([G * math.sin(th), 0.0, G * math.cos(th)])
            raw = f / np.array(err.get("scale", (1.0, 1.0, 1.0))) + np.array(err.get("offset", (0.0, 0.0, 0.0)))
            ch[f"{imu.prefix}_ax"] = raw[0] + rng.normal(0, IMU_NOISE, n)
            ch[f"{imu.prefix}_az"] = raw[2] + rng.normal(0, IMU_NOISE, n)
            ch[f"{imu.prefix}_gy"] = err.get("gyro_offset", 0.0) + rng.normal(0, 1e-3, n)
        out.append(Recording(np.arange(n) * DT, ch, meta={"name": f"bench_{deg}", "bench_angle": th}))
    return out


def test_imu_output_on_the_bench_then_mounting_on_the_machine(imu_fit, nominal, tmp_path):
    """Thesis 3.6 on a bench: offsets and scales of every unit within 10 % / 0.002 of the truth,
    including S2's, whose z offset and z scale the level machine cannot tell apart and whose x
    offset is one number with its mounting angle there. Held in ImuCalibration(output=...), the
    level-ground poses then give S2's mounting angle within 0.2° as well; the record reads back."""
    from dynweisys.calibration.procedures import ImuOutputCalibration, imu_output_from_record

    _, recs, _ = imu_fit
    bench = ImuOutputCalibration(machine=nominal).fit(_bench_recordings(nominal, IMU_ERRORS))
    assert not bench.report_["warnings"]
    for name, err in IMU_ERRORS.items():
        c = bench.corrections_[name]
        for j in (0, 2):
            assert c.offset[j] == pytest.approx(err["offset"][j], abs=max(0.10 * abs(err["offset"][j]), 2e-3)), (name, j)
            assert c.scale[j] == pytest.approx(err["scale"][j], abs=2e-3), (name, j)
    assert bench.corrections_["S3"].gyro_offset[1] == pytest.approx(0.002, abs=2e-4)
    est = ImuCalibration(machine=nominal, output=bench).fit(recs)
    geo = loader_geometry(nominal)
    for imu in geo.imus.values():
        c, err = est.corrections_[imu.name], IMU_ERRORS[imu.name]
        assert c.offset == bench.corrections_[imu.name].offset and c.scale == bench.corrections_[imu.name].scale
        assert abs(c.mount_angle - (imu.mount_angle + err["mount"])) < math.radians(0.2), imu.name
        assert est.determined_[imu.name]["mount_angle"], imu.name
    assert not any("offset" in w or "held at 1" in w for w in est.report_["warnings"]), est.report_["warnings"]
    rec = CalibrationRecord(machine="test")
    rec.add("imu_output", bench.to_entry())
    back = imu_output_from_record(CalibrationRecord.from_toml(rec.to_toml(tmp_path / "b.toml")))
    assert {k: (v.offset, v.scale, v.gyro_offset) for k, v in back.items()} == \
        {k: (v.offset, v.scale, v.gyro_offset) for k, v in bench.corrections_.items()}


def test_imu_output_bench_errors(nominal):
    """Too few distinct positions: the scale is held at 1 with a warning; no fixture angle or an
    unknown unit is an error."""
    from dynweisys.calibration.procedures import ImuOutputCalibration

    est = ImuOutputCalibration(machine=nominal).fit(_bench_recordings(nominal, IMU_ERRORS, angles_deg=(0, 10)))
    assert est.corrections_["S3"].scale == (1.0, 1.0, 1.0)
    assert any("S3" in w and "scale_z" in w for w in est.report_["warnings"])
    bad = _bench_recordings(nominal, IMU_ERRORS, angles_deg=(0,))[0]
    bad.meta.pop("bench_angle")
    with pytest.raises(ValueError, match="fixture angle"):
        ImuOutputCalibration(machine=nominal).fit([bad])
    bad.meta["bench_angles"] = {"S9": 0.0}
    with pytest.raises(ValueError, match="unknown IMU"):
        ImuOutputCalibration(machine=nominal).fit([bad])


def test_imu_needs_absolute_reference(imu_fit, nominal):
    _, recs, _ = imu_fit
    with pytest.raises(ValueError, match="absolute reference"):
        ImuCalibration(machine=nominal).fit(recs[:4], poses=[{"boom_stroke": "min"}] * 4)


def test_imu_fit_only_the_x_scale(imu_fit, nominal):
    """fit_scale="x": the z scale stays at 1, the x scale is fitted; a bad value is refused."""
    _, recs, full = imu_fit
    est = ImuCalibration(machine=nominal, fit_scale="x").fit(recs)
    for name in ("S3", "S4"):
        assert est.corrections_[name].scale[2] == pytest.approx(1.0, abs=1e-9)
        assert est.corrections_[name].scale[0] == pytest.approx(full.corrections_[name].scale[0], abs=0.01)
        assert not est.determined_[name]["scale_z"]
    with pytest.raises(ValueError, match="fit_scale"):
        ImuCalibration(machine=nominal, fit_scale="y")


def test_imu_correction_improves_position_detection(imu_fit, urdf, nominal):
    """The calibrated corrections feed the position detection; φ_BM gets better than nominal."""
    from dynweisys.calibration._base import analyse_recording

    m, recs, est = imu_fit
    rec, truth = _updown(Machine(urdf, imu_errors=IMU_ERRORS, seed=42), 0.06, "check", lo=1.0, hi=1.4)
    kin_nom = analyse_recording("n", rec, nominal, None, 10)
    kin_cal = analyse_recording("c", rec, nominal, est.corrections_, 10)
    true = truth["phi_bm"][kin_nom.index]
    e_nom = np.nanmax(np.abs(kin_nom.phi_bm[20:] - true[20:]))
    e_cal = np.nanmax(np.abs(kin_cal.phi_bm[20:] - true[20:]))
    assert e_cal < math.radians(0.25) < e_nom


# ------------------------------------------------------------------------------------------------
# record, CLI entry, contract
# ------------------------------------------------------------------------------------------------
def test_record_round_trip(tmp_path, slow_runs, friction_fit, imu_fit, nominal):
    _, rec, _ = slow_runs[0]
    red = ReducedModelCalibration(machine=nominal).fit(rec)
    record = build_record(nominal.spec.name, [red, friction_fit, imu_fit[2]], notes="test")
    p = record.to_toml(tmp_path / "cal.toml")
    back = CalibrationRecord.from_toml(p)
    assert back.to_dict() == record.to_dict()
    for key, est in (("reduced_model", red), ("friction", friction_fit), ("imu", imu_fit[2])):
        assert back.get(key).values == {k: (v, u) for k, (v, u) in est.to_entry().values.items()} or \
            back.get(key).to_dict()["values"] == est.to_entry().to_dict()["values"]
    assert friction_from_record(back) == friction_fit.coefficients_
    assert imu_corrections_from_record(back) == imu_fit[2].corrections_
    assert np.allclose(back.get("reduced_model", "r_cog_sum"), red.r_cog_sum_, rtol=0, atol=0)


def test_calibrate_main_writes_and_updates(tmp_path, lifts):
    paths = []
    for k, r in enumerate(lifts[1:]):
        save_recording(r, tmp_path / f"lift{k}")
        paths.append(tmp_path / f"lift{k}")
    out = tmp_path / "cal" / "m.toml"
    rec = calibrate_main("line_drop", paths, machine=reference_urdf(), output=out, plot=True)
    assert out.is_file() and (tmp_path / "cal" / "m.line_drop.png").is_file()
    assert line_drop_from_record(CalibrationRecord.from_toml(out)) == line_drop_from_record(rec)
    with pytest.raises(ValueError, match="unknown calibration procedure"):
        calibrate_main("nope", paths, output=out)
    assert set(PROCEDURES) == {"pressure_offsets", "imu_output", "imu", "reduced_model", "friction", "line_drop",
                               "common_system", "time_lag", "cavitation"}
    both = calibrate_main("cavitation", paths, machine=reference_urdf(), output=out)   # updates the record
    assert "line_drop" in both and "cavitation" in both and "line_drop" in CalibrationRecord.from_toml(out)


def test_contract_and_plots(tmp_path, slow_runs, friction_fit, imu_fit, nominal):
    est = ReducedModelCalibration(machine=nominal, m_sum=500.0)
    assert est.get_params()["m_sum"] == 500.0 and not hasattr(est, "r_cog_sum_")
    with pytest.raises(NotFittedError):
        est.to_entry()
    _, rec, _ = slow_runs[0]
    assert est.fit(rec) is est
    for k, e in (("red", est), ("fr", friction_fit), ("imu", imu_fit[2])):
        p = e.plot(tmp_path / f"{k}.png")
        assert p.stat().st_size > 5000


# ------------------------------------------------------------------------------------------------
# on the plant (slow; DYNWEISYS_SLOW=1 to run): the chain's recordings and fit are the session
# fixture ``plant_reference`` of conftest.py, shared with tests/test_calibration_plant.py
# ------------------------------------------------------------------------------------------------
_SLOW = pytest.mark.skipif(not __import__("os").environ.get("DYNWEISYS_SLOW"), reason="slow: set DYNWEISYS_SLOW=1")


@pytest.mark.slow
@_SLOW
def test_plant_friction_held_out(plant_reference):
    """Fit on the 15 and 60 mm/s movements, ≥ 80 % of the friction variance explained at 30 and
    100 mm/s (measured on the current plant: R² = 0.96 with the compensated reference, −0.03 with
    the thesis' plain mean)."""
    M, work, procs, _ = plant_reference
    bs, bk = load_recording(work / "boom_speeds"), load_recording(work / "bucket_speeds")

    def sl(r, a, b, n):
        x = r.slice(a, b)
        x.meta["name"] = n
        return x

    fit = [sl(bs, 0, 72, "b15"), sl(bs, 109.5, 130, "b60"), sl(bk, 0, 54.6, "k15"), sl(bk, 82, 97.6, "k60")]
    held = [sl(bs, 71.5, 110, "b30"), sl(bs, 129.5, 200, "b100"), sl(bk, 54.2, 82.2, "k30"), sl(bk, 97.2, 200, "k100")]
    est = FrictionCalibration(line_drop=procs["line_drop"].line_drop_).fit(fit)
    assert est.score(held) >= 0.80


# the plant-level bars of issue #7 (merged CoG, IMU, line drop, sensor zero): tests/test_calibration_plant.py


# ---------------------------------------------------------------- time lag (2.5), on the plant
@pytest.fixture(scope="module")
def empty_moves_with_lag():
    """Empty boom up/down twice: without and with a 30 ms CAN delay of the IMUs (otherwise ideal)."""
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import configuration_1

    sc = configuration_1(payload_mass=0.0, speeds=(0.08,), low=0.1, high=0.8, bucket=0.4, dwell=0.5, seed=5)
    out = {}
    for lag in (0.0, 0.03):
        eff = PlantEffects().enable(sensor_time_lag={"imu_delay": lag}) if lag else PlantEffects()
        plant = Plant(None, effects=eff, as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain, seed=5)
        out[lag] = plant.run(sc, progress=False)[0]
    return out


def test_time_lag_recovers_an_injected_imu_delay(empty_moves_with_lag):
    from dynweisys.calibration.time_lag import TimeLagCalibration

    grid = np.arange(0.0, 0.0651, 0.005)
    base = TimeLagCalibration(payload=0.0, delays=grid, calibration=None).fit([empty_moves_with_lag[0.0]])
    lag = TimeLagCalibration(payload=0.0, delays=grid, calibration=None).fit([empty_moves_with_lag[0.03]])
    # the IMUs' rate differentiator lags one sample (10 ms) in both runs, found from the IMU channels
    assert base.derivative_delay_ == pytest.approx(0.01, abs=5e-4)
    assert lag.derivative_delay_ == pytest.approx(0.01, abs=5e-4)
    assert lag.delay_ - base.delay_ == pytest.approx(0.03, abs=0.0075)
    assert lag.report_["spread_at_best_kg"] < 0.9 * lag.report_["spread_at_zero_kg"]  # measured 0.81
    entry = lag.to_entry()
    assert entry.value("pressure_delay") == lag.delay_ and entry.values["pressure_delay"][1] == "s"


# ---------------------------------------------------------------- range floor (cavitation), on the plant
def test_cavitation_floor_is_found_and_mends_the_lowered_boom_force():
    """Lowering the boom with 1024 kg on the plant (no friction, ideal sensors but for their 0-bar
    range floor): the rod chambers cavitate at the plant's −0.9 bar and their sensor reads 0 bar.
    The procedure finds the floor in the pressure channels alone; with its entry the weigher's
    boom force comes close to the plant's cylinder forces on the clipped samples (measured: mean
    error −735 N as read, −56 N with the substitute: a chamber on its way down to −0.9 bar is
    clipped too), and batch and stream agree."""
    from dynweisys.calibration.cavitation import CavitationCalibration
    from dynweisys.calibration.procedures import build_record
    from dynweisys.recording import Recording
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import configuration_1
    from dynweisys.weigher import Weigher

    sc = configuration_1(payload_mass=1024.0, speeds=(0.08, 0.15), low=0.1, high=0.8, bucket=0.4, dwell=0.5, seed=5)
    rec, truth = Plant(None, as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain, seed=5).run(sc, progress=False)
    est = CavitationCalibration().fit([rec])
    assert est.pressure_floor_ == 0.0 and "p_boom_b" in est.report_["clipped"]
    assert est.cavitation_pressure_ == -0.9e5
    record = build_record("jd683_nsl", [est])
    tt = np.asarray(truth.time)
    f_true = sum(np.interp(rec.time, tt, np.asarray(truth.channels[f"force_boom_cyl_{s}"], float)) for s in "lr")
    clip = np.asarray(rec.channels["p_boom_b"]) <= 0.0
    assert clip.sum() > 200
    err = {}
    for label, w in (("as read", Weigher(friction=False)), ("floor", Weigher(calibration=record, friction=False))):
        res = w.run(rec)
        err[label] = float(np.nanmean((res.signals["f_raw_boom"] - f_true)[clip]))
    assert err["as read"] < -400.0 and abs(err["floor"]) < 0.15 * abs(err["as read"]), err
    w = Weigher(calibration=record, friction=False)
    assert w.cavitation_pressure == -0.9e5
    sl = slice(0, 600)
    batch = w.run(Recording(rec.time[sl], {k: v[sl] for k, v in rec.channels.items()}, {}))
    s = w.stream()
    out = np.array([s.update({"t": t, **{k: rec.channels[k][i] for k in rec.channels}}).mass
                    for i, t in enumerate(rec.time[sl])])
    np.testing.assert_allclose(out, batch.mass, rtol=1e-9, atol=1e-9, equal_nan=True)
    # no plateau (a sensor whose range goes below the chamber's pressure): the floor is NaN and
    # the weigher takes the readings as they are
    rng = np.random.default_rng(0)
    dry = CavitationCalibration().fit([Recording(rec.time, {
        **rec.channels, **{k: rec.channels[k] + rng.normal(0.0, 1e3, len(rec.time)) for k in ("p_boom_b", "p_bucket_a")}}, {})])
    assert np.isnan(dry.pressure_floor_) and dry.report_["warnings"]
    assert Weigher(calibration=build_record("jd683_nsl", [dry])).cavitation_pressure is None
