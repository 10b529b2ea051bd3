"""Tests of the gap diagnosis (dynweisys.gap).

Independent truth: synthetic residual tables (:func:`synthetic_table`: the thesis' reduced loader
moving between random poses, white + AR(1) noise of known size) into which a signature is
injected with known coefficients (:func:`inject`). The diagnosis must name the effect, recover
its size, keep held-out blocks out of every fit, blame nothing on pure noise, and say when two
candidates cannot be told apart.
"""

from __future__ import annotations

import ast
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dynweisys.gap.diagnose import block_folds, diagnose, reference_fit, torque_lag
from dynweisys.gap.harness import (
    TARGETS,
    background_and_noise,
    benchmark_main,
    fake_plant,
    inject,
    print_benchmark,
    replay_benchmark,
    run_benchmark,
    synthetic_table,
)
from dynweisys.gap.report import FIGURES, diagnose_main, write_report
from dynweisys.gap.residuals import ResidualTable, stage_residuals, time_derivative
from dynweisys.gap.signatures import (
    SIGNATURES,
    Correction,
    CorrectionTerm,
    Signature,
    grid_columns,
    register_all,
    signature_columns,
)

GAP = Path(__file__).resolve().parents[1] / "dynweisys" / "gap"


@pytest.fixture(scope="module")
def base():
    """Three one-minute recordings (0, 1024, 306 kg), noise 4 kg white + 2 kg AR(1)."""
    return synthetic_table(seed=11, n_recordings=3, duration=60.0)


# ------------------------------------------------------------------------------ residuals
def test_stage_residuals_by_hand():
    n = 5
    d = {"time": np.arange(n) * 0.01, "payload_true": np.array([0, 0, 100, 100, 100.0]),
         "payload_est": np.zeros(n), "tq1_meas": np.full(n, 3000.0), "tq2_meas": np.full(n, 50.0),
         "tq1_model": np.full(n, 1000.0), "tq2_model": np.full(n, 40.0),
         "denominator": np.full(n, 20.0), "phi_bm": np.linspace(0, 0.1, n), "phi_4": np.zeros(n),
         "stroke_boom": np.ones(n), "v_boom": np.zeros(n), "p_boom_a": np.full(n, 1e6),
         "s3_ax": np.zeros(n)}
    tb = ResidualTable.from_dict(d)
    st = stage_residuals(tb)
    # ΔTQ1 − ΔTQ2 = 2000 − 10 = 1990; minus m·D = 0 or 2000
    np.testing.assert_allclose(st["r_diff"], [1990, 1990, -10, -10, -10])
    np.testing.assert_allclose(st["e"], [99.5, 99.5, -0.5, -0.5, -0.5])
    # without payload torques r_j1 is only defined for the empty loader
    assert np.isfinite(st["r_j1"][:2]).all() and np.isnan(st["r_j1"][2:]).all()
    assert tb.functions == ("boom",) and "p_boom_a" in tb.pressure and "s3_ax" in tb.imu
    np.testing.assert_allclose(tb.dphi_bm, 0.025 / 0.01, rtol=1e-12)   # derived rate
    with pytest.raises(KeyError, match="missing columns"):
        ResidualTable.from_dict({"time": np.zeros(2)})


def test_from_weigh_result_fills_the_difference_form(base):
    from types import SimpleNamespace

    from dynweisys.gap.residuals import from_weigh_result

    n = len(base)
    sel = base.recording_id == 1
    sig = {"tq1_meas": base.tq1_meas[sel], "tq2_meas": base.tq2_meas[sel],
           "model_difference": (base.tq1_model - base.tq2_model)[sel],
           "denominator": base.denominator[sel], "phi_bm": base.phi_bm[sel],
           "phi_4": base.phi_4[sel], "tilt": base.tilt[sel],
           "stroke_boom": base.stroke["boom"][sel],
           "stroke_velocity_boom": base.stroke_velocity["boom"][sel]}
    mass = base.payload_est[sel].copy()
    mass[:10] = np.nan
    res = SimpleNamespace(time=base.time[sel], mass=mass, valid=np.isfinite(mass), signals=sig)
    rec = SimpleNamespace(channels={"p_boom_a": base.pressure["p_boom_a"][sel],
                                    "s3_ax": base.imu["s3_ax"][sel], "oil_temp": np.ones(n)})
    tb = from_weigh_result(res, base.payload_true[sel][0], rec, recording_name="r1")
    ref = base.subset(sel)
    np.testing.assert_allclose(stage_residuals(tb)["r_diff"], stage_residuals(ref)["r_diff"])
    assert tb.functions == ("boom",) and set(tb.pressure) == {"p_boom_a"}
    assert set(tb.imu) == {"s3_ax"} and not tb.valid[:10].any() and tb.valid[10:].all()
    np.testing.assert_allclose(tb.dphi_bm[5:-5], ref.dphi_bm[5:-5], rtol=1e-6, atol=1e-9)


def test_concat_keeps_recordings_apart(base):
    two = ResidualTable.concat([base, base])
    assert len(two) == 2 * len(base)
    assert np.unique(two.recording_id).size == 2 * np.unique(base.recording_id).size
    # a derivative never crosses a boundary: the time-lag column is identical in both halves
    X, _ = signature_columns("sensor_time_lag", two)
    np.testing.assert_allclose(X[:len(base)], X[len(base):])


# ------------------------------------------------------------------------------ held out
def test_block_folds_hold_out_whole_blocks_with_guard(base):
    folds = block_folds(base, base.valid, block_s=10.0, n_folds=5, guard_s=1.0, seed=3)
    tested = np.concatenate([f.test for f in folds])
    assert np.array_equal(np.sort(tested), np.arange(len(base)))    # each sample once
    blocks = (np.floor(base.time / 10.0) + 10 * base.recording_id).astype(int)
    for f in folds:
        assert np.intersect1d(f.train, f.test).size == 0
        # held-out blocks are whole blocks
        held = np.isin(blocks, blocks[f.test])
        assert np.array_equal(np.flatnonzero(held), np.sort(f.test))
        # no training sample within the guard band of a held-out sample of its recording
        for r in np.unique(base.recording_id):
            tr = f.train[base.recording_id[f.train] == r]
            te = f.test[base.recording_id[f.test] == r]
            if tr.size and te.size:
                gap = np.min(np.abs(base.time[tr][:, None] - base.time[te][None, ::20]))
                assert gap >= 1.0 - 0.2 - 1e-9   # subsampled test grid: within 20 samples


def test_no_fit_sees_a_held_out_sample(base):
    log = []
    d = diagnose(base, candidates=["extra_boom_mass", "stribeck"], fit_log=log)
    folds = d.settings["folds"]
    assert log, "no fit logged"
    for train in log:
        k = [i for i, (tr, _) in enumerate(folds) if np.array_equal(tr, train)]
        assert k, "a fit used a training set that is not a fold's"
        assert np.intersect1d(train, folds[k[0]][1]).size == 0


def test_memoriser_is_not_rewarded_out_of_sample(base):
    # 60 random-walk columns fit noise in sample but carry nothing to held-out blocks
    rng = np.random.default_rng(5)
    walks = np.cumsum(rng.normal(size=(len(base), 60)), axis=0)

    def memoriser(table):
        return walks * table.denominator[:, None], [f"w{i}" for i in range(60)]
    sig = Signature("memoriser", memoriser)
    X, _ = signature_columns(sig, base)
    e = stage_residuals(base)["e"]
    Z = X / base.denominator[:, None]
    b, *_ = np.linalg.lstsq(Z, e, rcond=None)
    in_sample = 1 - np.sum((e - Z @ b) ** 2) / np.sum(e ** 2)
    assert in_sample > 0.05        # it does fit the noise in sample ...
    d = diagnose(base, candidates={"memoriser": sig})
    assert d.ranking[0].gain < 0.0 and not d.ranking[0].significant   # ... but not held out
    assert d.selected == []


# ------------------------------------------------------------------------------ which / how far
CLEAR = ["extra_boom_mass", "inertia_error", "sensor_time_lag", "stribeck", "imu_misalignment",
         "standstill_settling", "swinging_payload", "elastic_deflection", "hose_forces"]


def test_reference_recordings_take_a_shared_part_off_the_fitted_magnitudes():
    """A part of an effect that the reference recordings carry as well (the background a real
    chain shares with its commissioning runs) comes off: the diagnosis' coefficients are the
    sum, ``reference_coefficients`` the shared part and ``change`` the new one, each to 10 %
    of its size, fitted on independent noise, and ``change_correction`` corrects the new part.
    The reference changes neither the selection nor the correction."""
    effect = "extra_boom_mass"
    ref0, run0 = (synthetic_table(seed=s, n_recordings=3, duration=60.0) for s in (21, 22))
    shared = np.array([0.6, -0.5])      # the background's projection, the same in both
    new = np.array([1.0, 0.4])          # what changed since the reference
    X, _ = signature_columns(SIGNATURES[effect], ref0)
    scale = 15.0 / float(np.sqrt(np.mean((X[ref0.valid] @ new / ref0.denominator[ref0.valid]) ** 2)))
    shared, new = shared * scale, new * scale        # 15 kg RMS new, about 12 kg shared
    ref = inject(ref0, effect, shared)
    run = inject(inject(run0, effect, shared), effect, new)
    d = diagnose(run, 2000.0, reference=ref)
    d0 = diagnose(run, 2000.0)
    assert d.selected == d0.selected and d.selected[0] == effect
    m, m0 = d.magnitudes[0], d0.magnitudes[0]
    assert m["coefficients"] == m0["coefficients"] and "change" not in m0
    names = list(m["coefficients"])
    fitted, r, ch = (np.array([mm[k] for k in names]) for mm in
                     (m["coefficients"], m["reference_coefficients"], m["change"]))
    np.testing.assert_allclose(ch, fitted - r)
    print("relative errors", [round(float(np.linalg.norm(a - b) / np.linalg.norm(b)), 3) for a, b in
                              ((fitted, shared + new), (r, shared), (ch, new))])
    assert np.linalg.norm(fitted - shared - new) < 0.1 * np.linalg.norm(shared + new)
    assert np.linalg.norm(r - shared) < 0.1 * np.linalg.norm(shared)
    assert np.linalg.norm(ch - new) < 0.1 * np.linalg.norm(new)
    # the change as a correction: the new part's torque to 10 % RMS; none without a reference
    Xr, _ = signature_columns(SIGNATURES[effect], run)
    want = Xr @ new
    got = d.change_correction.torque(run)
    assert np.sqrt(np.mean((got - want) ** 2)) < 0.1 * np.sqrt(np.mean(want ** 2))
    assert d0.change_correction is None
    assert diagnose(run0, 2000.0, reference=ref).change_correction.terms == ()   # nothing named
    # the reference fit alone, as the API gives it
    alone = reference_fit(ref, [(effect, m["params"], names)])[0]
    np.testing.assert_allclose([alone[k] for k in names], r)
    # a reference without a usable sample is refused, not a silent NaN
    with pytest.raises(ValueError, match="no usable sample"):
        reference_fit(replace(ref, valid=np.zeros(len(ref), bool)), [(effect, m["params"], names)])


@pytest.mark.parametrize("effect", CLEAR)
def test_single_effect_named_first_and_sized(base, effect):
    sig = SIGNATURES[effect]
    params = sig.grid[-1]
    tb, beta = inject(base, effect, params=params, magnitude_kg=12.0, seed=7,
                      return_coefficients=True)
    d = diagnose(tb, 2000.0)
    assert d.selected[0] == effect, d.top[:3]
    m = d.magnitudes[0]
    assert m["params"] == params
    assert abs(m["rms_kg"] - 12.0) < 0.2 * 12.0
    fitted = np.array(list(m["coefficients"].values()))
    assert np.linalg.norm(fitted - beta) < 0.2 * np.linalg.norm(beta)
    # the correction closes most of the held-out gap (noise RMS ≈ 4.5 kg stays)
    assert d.shrink[-1]["rms_kg"] < 0.6 * d.shrink[0]["rms_kg"]


def test_spectrum_finds_a_pendulum_band(base):
    tb = inject(base, "swinging_payload", params={"length": 1.2}, magnitude_kg=12.0, seed=3)
    d = diagnose(tb, candidates=["swinging_payload", "inertia_error"])
    assert d.spectrum["pendulum_length_m"] == pytest.approx(1.2, rel=0.15)
    assert d.spectrum["pendulum_excess"] > 4.0 and any("pendulum" in m for m in d.messages)
    d0 = diagnose(base, candidates=["inertia_error"])
    assert d0.spectrum["pendulum_excess"] < 4.0


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_no_effect_blames_nothing(seed):
    tb = synthetic_table(seed=seed, n_recordings=3, duration=60.0)
    d = diagnose(tb, 2000.0)
    assert d.selected == []
    assert any("No candidate" in m for m in d.messages)
    # the white-noise floor is found: 4 kg white noise
    assert d.noise_floor_kg == pytest.approx(4.0, rel=0.15)


def test_collinear_candidates_reported_indistinguishable(base):
    # "twin": the same gravity-lever space in another basis plus a tiny independent part
    def twin(table):
        X, _ = SIGNATURES["extra_boom_mass"].columns(table)
        return np.column_stack([X[:, 0] + X[:, 1], X[:, 0] - X[:, 1]]), ["a", "b"]
    cands = {"extra_boom_mass": SIGNATURES["extra_boom_mass"], "twin": Signature("twin", twin),
             "inertia_error": SIGNATURES["inertia_error"]}
    tb = inject(base, "extra_boom_mass", [1.0, 0.5], magnitude_kg=12.0)
    d = diagnose(tb, candidates=cands)
    assert d.selected[0] in ("extra_boom_mass", "twin")
    assert any(set(g) >= {"extra_boom_mass", "twin"} for g in d.collinear_groups)
    assert "inertia_error" not in d.collinear_groups[0]
    i, j = d.cca_names.index("extra_boom_mass"), d.cca_names.index("twin")
    assert d.cca[i, j] > 0.999
    msg = next(m for m in d.messages if "cannot be told apart" in m)
    # what to record next: the registry effect's hint (the ad-hoc twin has none)
    assert SIGNATURES["extra_boom_mass"].separated_by in msg and "twin:" not in msg


def test_two_effects_selected_and_unexplained_flag(base):
    tb = inject(base, "extra_boom_mass", magnitude_kg=12.0, seed=1)
    tb = inject(tb, "inertia_error", magnitude_kg=10.0, seed=2)
    d = diagnose(tb)
    assert set(d.selected[:2]) == {"extra_boom_mass", "inertia_error"}
    assert not d.left_unexplained
    # a structured residual no candidate has: a slow sine in time
    t = tb.time
    odd = inject(base, "imu_bias", [0.0, 0.0])  # copy
    wave = 15.0 * np.sin(2 * np.pi * t / 7.3 + tb.recording_id)
    odd = ResidualTable.concat([odd]).with_payload_est(odd.payload_est + wave)
    odd.tq1_meas = odd.tq1_meas + wave * odd.denominator
    d2 = diagnose(odd, candidates=["inertia_error", "stribeck"])
    assert d2.left_unexplained and d2.selected == []


def test_a_residual_at_standstill_is_said_to_sit_there(base):
    """A payload error that only the standstill samples carry (a friction level held by
    stiction, which no candidate describes) is reported where it sits: its share of the
    remaining mean square against the standstill samples' share, and a message; the same
    error spread over all samples is not."""
    from dynweisys.gap.diagnose import regimes

    still = regimes(base)["state"] == "standstill"
    assert 0.05 < still.mean() < 0.6               # the synthetic moves do stop
    rng = np.random.default_rng(3)
    level = np.repeat(rng.choice([-25.0, 25.0], len(base) // 200 + 1), 200)[:len(base)]
    cands = ["inertia_error", "stribeck", "oil_temperature"]

    def with_error(err):
        tb = ResidualTable.concat([base]).with_payload_est(base.payload_est + err)
        tb.tq1_meas = tb.tq1_meas + err * tb.denominator
        return diagnose(tb, candidates=cands)

    d = with_error(np.where(still, level, 0.0))
    s = d.standstill
    assert s["share_samples"] == pytest.approx(still[d.settings["usable_index"]].mean())
    assert s["share_residual"] > 0.5 and s["concentration"] > 2.0
    assert any("at standstill" in m for m in d.messages)
    d2 = with_error(level * np.sqrt(still.mean()))  # the same mean square, everywhere
    assert d2.standstill["concentration"] < 1.5
    assert not any("at standstill" in m for m in d2.messages)


def test_outlier_option_keeps_spikes_out_of_the_fit(base):
    # ±400 kg spikes at 1 % of the samples swamp a 6 kg offset; a MAD cut lets it through
    rng = np.random.default_rng(8)
    spikes = np.where(rng.random(len(base)) < 0.01, 400.0, 0.0) * rng.choice([-1, 1], len(base))
    offset = 6.0 * 2.95 * 9.81          # torque of 6 kg at D ≈ 2.95 g [N m]
    tb = inject(base, "imu_bias", [offset, 0.0])
    tb = tb.with_payload_est(tb.payload_est + spikes)
    tb.tq1_meas = tb.tq1_meas + spikes * tb.denominator
    cands = ["imu_bias", "inertia_error", "stribeck"]
    plain = diagnose(tb, candidates=cands)
    d = diagnose(tb, candidates=cands, outlier_mad=6.0)
    assert plain.ranking[0].gain < 0.3 < 0.5 < d.ranking[0].gain
    assert d.selected == ["imu_bias"] and d.settings["n_outliers"] >= 0.008 * len(base)
    assert d.magnitudes[0]["coefficients"]["1"] == pytest.approx(offset, rel=0.1)
    assert any("left out of the fits" in m for m in d.messages)


def test_lowpass_option_keeps_the_coefficients(base):
    tb, beta = inject(base, "extra_boom_mass", magnitude_kg=8.0, seed=5, return_coefficients=True)
    d = diagnose(tb, candidates=["extra_boom_mass", "inertia_error", "stribeck"], lowpass_hz=1.0)
    assert d.selected == ["extra_boom_mass"] and d.settings["lowpass_hz"] == 1.0
    fitted = np.array(list(d.magnitudes[0]["coefficients"].values()))
    assert np.linalg.norm(fitted - beta) < 0.1 * np.linalg.norm(beta)
    # filtered white noise: most of the 4.5 kg noise is gone from the held-out error
    assert d.shrink[-1]["rms_kg"] < 2.5


def test_correction_subtracts_the_fitted_signature(base):
    tb, beta = inject(base, "inertia_error", magnitude_kg=10.0, seed=4, return_coefficients=True)
    c = Correction((CorrectionTerm("inertia_error", {}, beta, ("ddphi_bm", "ddphi_bu")),))
    fixed = c.apply(tb)
    np.testing.assert_allclose(stage_residuals(fixed)["e"], stage_residuals(base)["e"],
                               atol=1e-9)
    np.testing.assert_allclose(c.payload(tb), base.payload_est, atol=1e-9)
    d = diagnose(tb, candidates=["inertia_error", "extra_boom_mass"])
    err = d.correction.payload(tb) - tb.payload_true
    assert np.sqrt(np.mean(err ** 2)) < 1.05 * np.sqrt(np.mean(stage_residuals(base)["e"] ** 2))


def test_torque_lag_of_a_late_imu():
    tb = synthetic_table(seed=3, n_recordings=2, duration=60.0, payloads=(0.0,))
    # measured torque = model(t − τ) to first order: r = −τ · d/dt TQ_model
    c = -0.04 * time_derivative(tb, tb.tq1_model - tb.tq2_model)
    late = replace(tb, tq1_meas=tb.tq1_meas + c, payload_est=tb.payload_est + c / tb.denominator)
    assert torque_lag(late, late.valid) == pytest.approx(0.04, abs=0.008)
    assert abs(torque_lag(tb, tb.valid)) < 0.005


# ------------------------------------------------------------------------------ report, CLI
def test_report_builds(tmp_path, base):
    tb = inject(base, "extra_boom_mass", magnitude_kg=12.0, seed=1)
    d = diagnose(tb, candidates=["extra_boom_mass", "oil_mass", "inertia_error", "stribeck"])
    md = write_report(d, tmp_path / "rep")
    text = md.read_text()
    for section in ("## Findings", "## Where", "## Which", "## How far", "extra_boom_mass"):
        assert section in text
    import json

    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["selected"] == d.selected and summary["ranking"][0]["effect"] == d.top[0]
    assert [[c["effect"] for c in sc] for sc in summary["steps"]] == [[c.effect for c in sc] for sc in d.steps]
    assert d.collinear_groups and d.collinear_groups[0][0] == "extra_boom_mass"   # oil_mass ≈ it
    assert "to single out extra_boom_mass: standstill at several boom angles" in text
    share = d.standstill["share_residual"]
    assert 0.0 < share < 1.0 and summary["standstill"]["share_residual"] == pytest.approx(share)
    assert f"{100 * share:.0f} % of the remaining mean square" in text
    for f in FIGURES:
        p = tmp_path / "rep" / f
        assert p.stat().st_size > 5000 and p.read_bytes()[:4] == b"\x89PNG"
        assert f"({f})" in text


def test_diagnose_main_with_a_table_callable(tmp_path, base):
    seen = []

    def make_table(rec, machine, calibration, payload):
        seen.append((rec, machine, calibration, payload))
        return inject(synthetic_table(seed=rec, n_recordings=1, duration=60.0,
                                      payloads=(payload,)), "inertia_error", [300.0, 20.0])
    lines = []
    d = diagnose_main([1, 2, 3], "m.urdf", "cal.toml", [0.0, 1024.0, 500.0], tmp_path / "r",
                      make_table=make_table, print_fn=lines.append,
                      candidates=["inertia_error", "extra_boom_mass"])
    assert [s[3] for s in seen] == [0.0, 1024.0, 500.0] and seen[0][1] == "m.urdf"
    assert d.selected[0] == "inertia_error"
    assert (tmp_path / "r" / "report.md").exists() and "inertia_error" in lines[0]
    # with reference recordings (made into tables alike) the report gives the change since them
    seen.clear()
    d2 = diagnose_main([1, 2, 3], "m.urdf", "cal.toml", [0.0, 1024.0, 500.0], tmp_path / "r2",
                       make_table=make_table, print_fn=lines.append, reference=[4, 5],
                       reference_payload=[0.0, 1024.0], candidates=["inertia_error", "extra_boom_mass"])
    assert [s[0] for s in seen] == [1, 2, 3, 4, 5] and [s[3] for s in seen][3:] == [0.0, 1024.0]
    m = d2.magnitudes[0]
    assert m["coefficients"] == d.magnitudes[0]["coefficients"]
    assert m["reference_coefficients"]["ddphi_bm"] == pytest.approx(300.0, rel=0.1)  # the same injection
    assert abs(m["change"]["ddphi_bm"]) < 0.1 * 300.0
    text = (tmp_path / "r2" / "report.md").read_text()
    assert "change since the reference" in text and "change since" not in (tmp_path / "r" / "report.md").read_text()
    with pytest.raises(ValueError, match="reference_payload"):
        diagnose_main([1], "m", "c", 0.0, tmp_path / "r3", make_table=make_table, reference=[4])


# ------------------------------------------------------------------------------ harness
def test_twin_gap_leaves_out_samples_the_twin_cannot_use():
    """The gap is the run's error against its twin's over samples usable in *both*. A withheld
    effect moves poses and accelerations, so a sample the run can use may have a denominator
    near zero in its twin (on the plant: e = 2.5e5 kg at one sample, 653 kg RMS of gap after
    the low-pass instead of 36 kg). One such twin sample must not change the gap."""
    from dynweisys.gap.harness import _twin_gap

    clean = synthetic_table(seed=8, n_recordings=2, duration=60.0, payloads=(0.0, 1024.0))
    run = inject(clean, "extra_boom_mass", [40.0, 15.0], seed=1)
    d = diagnose(run, lowpass_hz=2.0, candidates=["extra_boom_mass", "inertia_error"])
    k = int(np.asarray(d.settings["usable_index"])[4321])
    den = clean.denominator.copy()
    den[k] = 1e-3 * np.sign(den[k])       # the twin's payload error there: r_diff / 1e-3
    spoiled = replace(clean, denominator=den)
    assert abs(stage_residuals(spoiled)["e"][k]) > 1e4
    ref = _twin_gap(d, clean, 2.0)
    got = _twin_gap(d, spoiled, 2.0)
    assert ref[0] > 10.0 and ref[1] < 0.5 * ref[0]     # the effect is there and mostly corrected
    np.testing.assert_allclose(got, ref, rtol=0.02)
    # a twin whose sample is not valid is left out alike
    invalid = replace(clean, valid=np.where(np.arange(len(clean)) == k, False, clean.valid))
    np.testing.assert_allclose(_twin_gap(d, invalid, 2.0), ref, rtol=0.02)


def test_twin_gap_low_passes_the_run_on_the_samples_both_can_use():
    """The mirror case: a sample the run can use and its twin cannot, with a large error in the
    run (on the plant: two samples of a bump near the weigher's denominator threshold in the
    twin, e = −253 and −347 kg, made seed 15's oil-mass gap 1.49 kg left instead of 0.68). If
    only the twin's low-pass leaves it out, the run's low-pass spreads it over the samples
    around and it counts as a gap the correction left. Both are low-passed on the joint
    samples: the added error is the same to 0.1 %, what is left moves only by the fit."""
    from dynweisys.gap.harness import _twin_gap

    clean = synthetic_table(seed=8, n_recordings=2, duration=60.0, payloads=(0.0, 1024.0))
    run = inject(clean, "extra_boom_mass", [40.0, 15.0], seed=1)
    cands = ["extra_boom_mass", "inertia_error"]
    d0 = diagnose(run, lowpass_hz=2.0, candidates=cands)
    k = int(np.asarray(d0.settings["usable_index"])[4321])
    tq = run.tq1_meas.copy()
    tq[k] += 300.0 * run.denominator[k]          # +300 kg at one sample of the run
    d = diagnose(replace(run, tq1_meas=tq), lowpass_hz=2.0, candidates=cands)
    assert k in set(np.asarray(d.settings["usable_index"]).tolist())   # the diagnosis used it
    twin = replace(clean, valid=np.where(np.arange(len(clean)) == k, False, clean.valid))
    ref, got = _twin_gap(d0, twin, 2.0), _twin_gap(d, twin, 2.0)
    assert ref[0] > 10.0 and ref[1] < 0.1 * ref[0]
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-3)
    np.testing.assert_allclose(got[1], ref[1], rtol=0.15)   # the run's low-pass alone: +68 %


def test_harness_scores_the_change_correction_against_the_baseline_runs():
    """A background that projects onto the withheld effect's columns and that the baseline
    correction does not take up (an extra-boom-mass-like part in every table, the baseline
    fitted without that candidate) is fitted into the run's correction: against the twin, which
    carries it too, that part counts as left. The change correction (less what the baseline runs
    carry, ``diagnose(reference=...)``) closes the effect's own gap; both figures are scored and
    printed."""
    sim, weigh = fake_plant(duration=60.0, n_recordings=2)
    shared = np.array([0.6, -0.5]) * 60.0

    def sim_bg(effects, magnitude, seed):
        return inject(sim(effects, magnitude, seed), "extra_boom_mass", shared)
    res = run_benchmark(sim_bg, weigh, effects=["extra_boom_mass"], n_null=0, seed=3, baseline_runs=2,
                        twins=True, magnitude_range=(15.0, 15.0),
                        diagnose_kwargs={"candidates": ["extra_boom_mass", "inertia_error", "stribeck"]},
                        baseline_kwargs={"candidates": ["stribeck", "inertia_error"]})
    assert "extra_boom_mass" not in res.baseline
    (r,) = res.runs
    assert r.selected[0] == "extra_boom_mass" and r.injected_kg == pytest.approx(15.0, rel=0.05)
    print(f"added {r.injected_kg:.1f} kg, left {r.gap_kg_after:.1f}, after the change correction "
          f"{r.gap_kg_after_change:.1f}")
    assert r.gap_kg_after > 0.5 * r.injected_kg          # the shared part counted as left
    assert r.gap_kg_after_change < 0.2 * r.injected_kg
    s = res.summary()
    assert s["gap_shrink_change"] == pytest.approx(r.gap_shrink_change) and s["gap_shrink_change"] > 0.8
    lines = []
    print_benchmark(res, print_fn=lines.append)
    assert any(ln.startswith("gap_change") for ln in lines)
    assert any(f"({r.gap_kg_after_change:5.1f})" in ln for ln in lines if ln.split()[1:2] == ["single"])
    # without baseline runs there is no reference and no such figure
    plain = run_benchmark(sim_bg, weigh, effects=["extra_boom_mass"], n_null=0, seed=3, twins=True,
                          magnitude_range=(15.0, 15.0),
                          diagnose_kwargs={"candidates": ["extra_boom_mass", "inertia_error", "stribeck"]})
    assert np.isnan(plain.runs[0].gap_kg_after_change) and "gap_shrink_change" not in plain.summary()


def test_harness_twins_measure_the_injected_gap_and_jobs_change_nothing(tmp_path):
    """Twin runs (same seed, no withheld effect) measure what the effect added: on the fake plant
    exactly the RMS payload contribution it was told to inject (the magnitude draw); a pair adds
    two such contributions (√2·magnitude for uncorrelated ones, within their correlation), and
    the runs without each member say that each added its own magnitude on top of the other. A
    correctly named effect's held-out correction closes most of that gap (the fake plant's
    signatures are exact: > 80 %), a result the noise-diluted ``shrink`` understates. Two
    forked workers give the same runs as one process."""
    sim, weigh = fake_plant(duration=60.0, n_recordings=3)
    kw = dict(effects=["extra_boom_mass", "sensor_time_lag"], pairs=[("extra_boom_mass", "sensor_time_lag")],
              n_null=1, magnitude_range=(8.0, 20.0), seed=4, twins=True, detectable_kg=12.0)
    res = run_benchmark(sim, weigh, **kw)
    for r in res.runs:
        if r.kind == "single":
            assert r.injected_kg == pytest.approx(r.magnitude, rel=0.02)
        elif r.kind == "pair":
            assert r.magnitude < r.injected_kg < 2 * r.magnitude
            np.testing.assert_allclose(r.member_kg, r.magnitude, rtol=0.02)
        else:
            assert np.isnan(r.injected_kg)
        if r.kind == "single" and r.top1:
            assert r.gap_shrink > 0.8 and r.gap_shrink > r.shrink
    s = res.summary()
    assert s["top1"] == 1.0 and s["gap_shrink_min"] > 0.8
    n_det = sum(r.kind == "single" and r.injected_kg >= 12.0 for r in res.runs)
    assert s["n_detectable"] == n_det
    pair = next(r for r in res.runs if r.kind == "pair")
    assert s["n_pairs_detectable"] == float(min(pair.member_kg) >= 12.0)
    par = run_benchmark(sim, weigh, jobs=2, save_dir=tmp_path / "runs", **kw)

    def key(runs):
        return [(r.truth, r.selected, None if np.isnan(r.injected_kg) else round(r.injected_kg, 9))
                for r in runs]
    assert key(par.runs) == key(res.runs)
    # the tables the forked workers kept replay to the same runs; other settings reach diagnose
    assert key(replay_benchmark(tmp_path / "runs").runs) == key(res.runs)
    only = replay_benchmark(tmp_path / "runs", diagnose_kwargs={"candidates": ["sensor_time_lag"]})
    assert all(r.selected in ([], ["sensor_time_lag"]) for r in only.runs)
    assert [r.selected for r in only.runs if r.truth == ("extra_boom_mass",)] == [[]]
    with pytest.raises(ValueError, match="plain values"):
        run_benchmark(sim, weigh, effects=[], n_null=1, save_dir=tmp_path / "x",
                      diagnose_kwargs={"candidates": {"odd": object()}})
    (tmp_path / "runs" / "run001.pkl").unlink()
    with pytest.raises(FileNotFoundError, match="run001.pkl"):
        replay_benchmark(tmp_path / "runs")


def test_a_benchmark_cut_off_resumes_and_a_subset_has_the_full_draws(tmp_path, capsys):
    """``tasks=`` simulates some of a benchmark's runs with the full benchmark's draws (the same
    truth, magnitude, tables and scores as there); ``resume=True`` loads the runs a folder
    holds and simulates only the missing ones (a run deleted, as a cut-off benchmark leaves
    it, is simulated alone, the baseline runs not at all), giving the full benchmark's
    result; a folder of another benchmark is refused before anything is written. Replay
    scores a folder's subset; the CLI takes ranges and prints each run's position."""
    from dynweisys.cli import main
    from dynweisys.gap.harness import BenchmarkSetupError, benchmark_tasks

    sim, weigh = fake_plant(duration=40.0, n_recordings=2)
    calls = []

    def counted(effects, magnitude, seed):
        calls.append(tuple(effects))
        return sim(effects, magnitude, seed)
    cand = {"candidates": ["extra_boom_mass", "sensor_time_lag", "hose_forces"]}
    kw = dict(effects=["extra_boom_mass", "sensor_time_lag"], pairs=[("extra_boom_mass", "sensor_time_lag")],
              n_null=1, magnitude_range=(8.0, 20.0), seed=9, twins=True, baseline_runs=1, diagnose_kwargs=cand)
    plan = benchmark_tasks(kw["effects"], 1, kw["pairs"], 1)
    assert plan == [("single", ("extra_boom_mass",)), ("single", ("sensor_time_lag",)),
                    ("pair", ("extra_boom_mass", "sensor_time_lag")), ("none", ())]
    full = run_benchmark(counted, weigh, save_dir=tmp_path / "full", **kw)
    assert len(calls) == 1 + 2 + 2 + 4 + 1      # baseline, singles with twins, pair with 3, null

    def key(r):
        return (r.index, r.truth, r.magnitude, r.selected, round(r.injected_kg, 9) if r.truth else None,
                round(r.gap_kg_after, 9) if r.truth else None)
    assert [r.index for r in full.runs] == [0, 1, 2, 3]
    calls.clear()
    part = run_benchmark(counted, weigh, tasks=[2, 1], save_dir=tmp_path / "part", **kw)
    assert [key(r) for r in part.runs] == [key(r) for r in full.runs[1:3]]
    assert sorted(p.name for p in (tmp_path / "part").glob("*.pkl")) == ["baseline.pkl", "run001.pkl", "run002.pkl"]
    assert len(calls) == 1 + 2 + 4
    # a cut-off benchmark: two runs never saved, one half-written (the temporary file)
    for name in ("run000.pkl", "run003.pkl"):
        (tmp_path / "part" / name).unlink(missing_ok=True)
    (tmp_path / "part" / "run000.pkl.part").write_bytes(b"\x80half")
    calls.clear()
    resumed = run_benchmark(counted, weigh, save_dir=tmp_path / "part", resume=True, **kw)
    assert calls == [("extra_boom_mass",), (), ()]          # run 0 with its twin, the null run
    assert [key(r) for r in resumed.runs] == [key(r) for r in full.runs]
    assert resumed.summary() == pytest.approx(full.summary(), nan_ok=True)
    assert not list((tmp_path / "part").glob("*.part")) and (tmp_path / "part" / "run000.pkl").is_file()
    # a table cut short (written before the writes went through a temporary file): simulated again
    (tmp_path / "part" / "run003.pkl").write_bytes((tmp_path / "part" / "run003.pkl").read_bytes()[:50])
    calls.clear()
    again = run_benchmark(counted, weigh, save_dir=tmp_path / "part", resume=True, **kw)
    assert calls == [()] and [key(r) for r in again.runs] == [key(r) for r in full.runs]
    # kept without twins, asked with them: simulated again, not scored without its twin
    run_benchmark(sim, weigh, tasks=[1], save_dir=tmp_path / "lean", **{**kw, "twins": False})
    calls.clear()
    again = run_benchmark(counted, weigh, tasks=[1], save_dir=tmp_path / "lean", resume=True, **kw)
    assert calls == [("sensor_time_lag",), ()] and key(again.runs[0]) == key(full.runs[1])
    before = (tmp_path / "part" / "index.json").read_text()
    with pytest.raises(BenchmarkSetupError, match="another benchmark.*seed"):
        run_benchmark(counted, weigh, save_dir=tmp_path / "part", resume=True, **{**kw, "seed": 10})
    assert (tmp_path / "part" / "index.json").read_text() == before
    with pytest.raises(BenchmarkSetupError, match="no run 4"):
        run_benchmark(counted, weigh, tasks=[4], **kw)
    with pytest.raises(BenchmarkSetupError, match="needs save_dir"):
        run_benchmark(counted, weigh, resume=True, **kw)
    # replay: a subset of a folder; a folder with runs missing names the way out
    sub = replay_benchmark(tmp_path / "full", tasks=[3, 0])
    assert [key(r) for r in sub.runs] == [key(full.runs[0]), key(full.runs[3])]
    (tmp_path / "full" / "run002.pkl").unlink()
    with pytest.raises(FileNotFoundError, match="run002.pkl.*resume"):
        replay_benchmark(tmp_path / "full")
    capsys.readouterr()
    assert main(["benchmark", "--replay", str(tmp_path / "full"), "--tasks", "0-1,3"]) == 0
    out = capsys.readouterr().out
    assert "3 runs" in out and "#3 none" in out and "#2 " not in out
    assert main(["benchmark", "--replay", str(tmp_path / "full"), "--tasks", "1,x"]) == 2
    assert "not a run number" in capsys.readouterr().err
    assert main(["benchmark", "--replay", str(tmp_path / "full"), "--tasks", "7"]) == 2
    assert "no run 7" in capsys.readouterr().err
    assert main(["benchmark", "--gap", "fake", "--resume"]) == 2
    assert "--save" in capsys.readouterr().err


def test_pairs_are_scored_over_those_whose_members_both_matter():
    """``pairs_top2_detectable`` counts the pairs each of whose members added at least the
    detectable RMS on top of the other; ``pairs_top2`` counts them all."""
    from dynweisys.gap.harness import BenchmarkResult, BenchmarkRun

    def run(sel, members):
        return BenchmarkRun("pair", ("a", "b"), 0.5, sel, sel, [], 0.3, 1.0, 30.0, 10.0,
                            member_kg=members)
    res = BenchmarkResult(runs=[run(["a"], [25.0, 4.0]), run(["a", "b"], [20.0, 12.0]),
                                run(["b", "c"], [11.0, 10.5])], names=["a", "b"], detectable_kg=10.0)
    s = res.summary()
    assert s["pairs_top2"] == pytest.approx(1 / 3)
    assert s["n_pairs_detectable"] == 2.0 and s["pairs_top2_detectable"] == 0.5
    assert "pairs_top2_detectable" not in BenchmarkResult(runs=[run(["a"], [])]).summary()


def test_benchmarks_pool_into_one_score(tmp_path, capsys):
    """Two kept benchmarks (other seeds) replayed together: each is scored as alone, and the
    pooled summary counts every run once (each fraction the run-weighted mean of the two, the
    confusion the sum); through the CLI each is printed, then the pooled table. Benchmarks
    with another detectable bar are refused. The figure draws the pooled confusion counts."""
    from dynweisys.cli import main
    from dynweisys.gap.harness import BenchmarkResult, plot_benchmark, pool_results

    sim, weigh = fake_plant(duration=60.0, n_recordings=2)
    kw = dict(effects=["extra_boom_mass", "sensor_time_lag"], pairs=[], n_null=1,
              magnitude_range=(3.0, 20.0), twins=True,
              diagnose_kwargs={"candidates": ["extra_boom_mass", "sensor_time_lag", "hose_forces"]})
    a = run_benchmark(sim, weigh, seed=5, save_dir=tmp_path / "a", **kw)
    b = run_benchmark(sim, weigh, seed=6, save_dir=tmp_path / "b", **kw)
    pooled = pool_results([a, b])
    assert len(pooled.runs) == len(a.runs) + len(b.runs) == 6
    sa, sb, sp = a.summary(), b.summary(), pooled.summary()
    for key, kind in (("top1", "single"), ("top1_group", "single"), ("null_clean", "none")):
        na = sum(r.kind == kind for r in a.runs)
        nb = sum(r.kind == kind for r in b.runs)
        assert sp[key] == pytest.approx((na * sa[key] + nb * sb[key]) / (na + nb))
    nd = sa["n_detectable"] + sb["n_detectable"]
    assert sp["n_detectable"] == nd
    if nd:
        assert sp["top1_detectable"] == pytest.approx(
            (np.nan_to_num(sa["top1_detectable"]) * sa["n_detectable"]
             + np.nan_to_num(sb["top1_detectable"]) * sb["n_detectable"]) / nd)
    np.testing.assert_array_equal(pooled.confusion()[1], a.confusion()[1] + b.confusion()[1])
    with pytest.raises(ValueError, match="detectable_kg"):
        pool_results([a, BenchmarkResult(detectable_kg=5.0)])
    with pytest.raises(ValueError):
        pool_results([])
    assert main(["benchmark", "--replay", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert out.count("== ") == 2 and "pooled over 2 benchmarks" in out
    pooled_part = out.split("pooled over 2 benchmarks")[1]
    top1_line = next(ln for ln in pooled_part.splitlines() if ln.startswith("top1 "))
    assert top1_line.split()[1] == f"{sp['top1']:.2f}"
    assert "runs (u: magnitude" not in pooled_part
    # the figure draws the same confusion counts (rows and columns without a run left out)
    drawn = plot_benchmark(pooled, tmp_path / "pooled.png")
    labels, M = pooled.confusion()
    np.testing.assert_array_equal(drawn, M[np.ix_(np.flatnonzero(M.sum(1)), np.flatnonzero(M.sum(0)))])
    assert drawn.sum() == sum(r.kind != "pair" for r in pooled.runs)
    assert plot_benchmark(BenchmarkResult(), tmp_path / "empty.png").shape == (0, 0)
    assert main(["benchmark", "--replay", str(tmp_path / "a"), str(tmp_path / "b"),
                 "--plot", str(tmp_path / "cli.png")]) == 0
    assert (tmp_path / "cli.png").stat().st_size > 10_000 and (tmp_path / "pooled.png").is_file()


def test_signature_adequacy_on_exact_injections(tmp_path, capsys):
    """On the fake plant the withheld effect is its own signature injected into the table (the
    twin: the same table without it), so each effect's own columns explain what it added to
    R² 1 (to 1e-6), and a candidate with other columns less; the table prints through the CLI,
    which refuses --adequacy without --replay."""
    from dynweisys.cli import main
    from dynweisys.gap.harness import signature_adequacy

    sim, weigh = fake_plant(duration=60.0, n_recordings=3)
    run_benchmark(sim, weigh, effects=["extra_boom_mass", "sensor_time_lag", "seal_friction"], pairs=[],
                  n_null=1, magnitude_range=(8.0, 20.0), seed=4, twins=True, save_dir=tmp_path / "runs",
                  diagnose_kwargs={"candidates": ["extra_boom_mass", "sensor_time_lag", "seal_friction"]})
    rows = signature_adequacy(tmp_path / "runs")
    assert sorted(r["truth"] for r in rows) == ["extra_boom_mass", "seal_friction", "sensor_time_lag"]
    for r in rows:
        assert r["own_r2"] > 1 - 1e-6, r
        assert r["best_other_r2"] < 0.9 and r["best_other"] != r["truth"], r
        assert r["added_kg"] == pytest.approx(r["magnitude"], rel=0.05)
    assert main(["benchmark", "--replay", str(tmp_path / "runs"), "--adequacy"]) == 0
    out = capsys.readouterr().out
    assert "signature adequacy" in out and "sensor_time_lag" in out
    assert main(["benchmark", "--gap", "fake", "--adequacy"]) == 2
    with pytest.raises(FileNotFoundError):
        signature_adequacy(tmp_path / "nothing")


def test_harness_with_fake_plant(tmp_path, capsys):
    from dynweisys.cli import main

    sim, weigh = fake_plant(duration=60.0, n_recordings=2)
    res = run_benchmark(sim, weigh, effects=["extra_boom_mass", "inertia_error",
                                             "sensor_time_lag"],
                        pairs=[("extra_boom_mass", "inertia_error")], n_null=2,
                        magnitude_range=(10.0, 20.0), seed=1,
                        diagnose_kwargs={"candidates": [
                            "extra_boom_mass", "oil_mass", "hose_forces", "inertia_error",
                            "sensor_time_lag", "imu_scale", "stribeck", "seal_friction"]})
    s = res.summary()
    assert s["top1"] == 1.0 and s["pairs_top2"] == 1.0 and s["null_clean"] == 1.0
    assert s["shrink"] > TARGETS["shrink"]
    labels, M = res.confusion()
    assert M.sum() == 5 and M[labels.index("none"), labels.index("none")] == 2
    # a chain with a gap of its own (a 26.5-ms lag, ≈ 10 kg RMS, the same in every table): the
    # baseline run's correction removes it first
    def sim_biased(effects, magnitude, seed):
        tb = sim(effects, magnitude, seed)
        return inject(tb, "sensor_time_lag", [0.0265])
    few = {"candidates": ["inertia_error", "sensor_time_lag", "extra_boom_mass", "stribeck"]}
    biased = run_benchmark(sim_biased, weigh, effects=["inertia_error"], n_null=1, seed=4,
                           diagnose_kwargs=few)
    assert biased.runs[-1].selected == ["sensor_time_lag"]      # without a baseline: blamed
    cal = run_benchmark(sim_biased, weigh, effects=["inertia_error"], n_null=1, seed=4,
                        baseline_runs=1, diagnose_kwargs=few)
    assert cal.baseline == ["sensor_time_lag"]
    assert cal.summary()["top1"] == 1.0 and cal.summary()["null_clean"] == 1.0
    assert cal.background == []          # one baseline run: nothing to split
    # the baseline's own settings: without the lag among its candidates it cannot remove it,
    # and the no-effect run is blamed again
    blind = run_benchmark(sim_biased, weigh, effects=["inertia_error"], n_null=1, seed=4,
                          baseline_runs=1, diagnose_kwargs=few,
                          baseline_kwargs={"candidates": ["inertia_error", "stribeck"]})
    assert "sensor_time_lag" not in blind.baseline and blind.runs[-1].selected[:1] == ["sensor_time_lag"]
    # kept and replayed (through the CLI): the baseline is fitted again from its own tables
    run_benchmark(sim_biased, weigh, effects=["inertia_error"], n_null=1, seed=4, baseline_runs=1,
                  diagnose_kwargs=few, save_dir=tmp_path / "cal")
    again = replay_benchmark(tmp_path / "cal")
    assert again.baseline == cal.baseline and [r.selected for r in again.runs] == [r.selected for r in cal.runs]
    blind_again = replay_benchmark(tmp_path / "cal", baseline_kwargs={"candidates": ["inertia_error", "stribeck"]})
    assert blind_again.baseline == blind.baseline and blind_again.runs[-1].selected == blind.runs[-1].selected
    assert main(["benchmark", "--replay", str(tmp_path / "cal")]) == 0
    assert "top1" in capsys.readouterr().out
    assert main(["benchmark", "--replay", str(tmp_path / "cal"), "--baseline", "rich"]) == 0
    assert "baseline correction: sensor_time_lag" in capsys.readouterr().out
    assert main(["benchmark", "--replay", str(tmp_path / "nowhere")]) == 2
    assert "index.json" in capsys.readouterr().err
    # --effects: only those are withheld (the fake plant); a name the diagnosis does not know is refused
    assert main(["benchmark", "--gap", "fake", "--quick", "--effects", "extra_boom_mass"]) == 0
    runs = [ln.split()[:3] for ln in capsys.readouterr().out.splitlines() if ln.split()[1:2] == ["single"]]
    assert runs == [["#0", "single", "extra_boom_mass"]]
    assert main(["benchmark", "--gap", "fake", "--effects", "extra_boom_mass,no_such_effect"]) == 2
    assert "no_such_effect" in capsys.readouterr().err
    out = []
    summary = benchmark_main(sim, weigh, effects=["imu_misalignment"], runs_per_effect=1,
                             pairs=(), n_null=1, seed=2, print_fn=out.append,
                             diagnose_kwargs={"candidates": ["imu_misalignment", "imu_bias",
                                                             "extra_boom_mass"]})
    assert summary["top1"] == 1.0 and any(line.startswith("top1") for line in out)


def test_stribeck_signature_follows_the_seal_load(base):
    """The plant's hump rises on the Coulomb level (eq. 2.35), and that level follows the seal
    loads (eq. 4.8 with the thesis fit, eq. 4.10): a stiction ratio raised from 1.15 to 1.7 at
    ẋ_s = 0.01 m/s, from the plant's friction law over the table's velocities and seal loads, is
    explained by the signature to R² > 0.98; a hump of one constant level per function (the
    former columns) explains much less."""
    from dynweisys.gap.signatures import _lever
    from dynweisys.sim.friction import THESIS_FRICTION_FIT, stribeck_level

    fit = THESIS_FRICTION_FIT
    y = np.zeros(len(base))
    level_only = []
    for fn in base.functions:
        v = base.stroke_velocity[fn]
        f_c = (fit["k_piston"] * base.seal_load_piston[fn] + fit["k_rod"] * base.seal_load_rod[fn]
               + fit["preload"])
        hump = stribeck_level(v, f_c, 1.7 * f_c, 0.01) - stribeck_level(v, f_c, 1.15 * f_c, 0.01)
        y += np.tanh(v / 0.001) * hump * _lever(base, fn)     # the signature's sign(v) (eq. 4.11)
        level_only.append(np.tanh(v / 0.001) * np.exp(-(v / 0.01) ** 2) * _lever(base, fn))
    X, names = signature_columns("stribeck", base, {"v_s": 0.01})
    assert len(names) == 2 * len(base.functions)

    def r2(A):
        b, *_ = np.linalg.lstsq(A, y, rcond=None)
        return 1 - np.sum((y - A @ b) ** 2) / np.sum(y ** 2)
    assert np.sqrt(np.mean(y ** 2)) > 20.0
    full, old = r2(X), r2(np.column_stack(level_only))
    assert full > 0.98 and old < 0.9, (full, old)       # measured 0.990 and 0.874
    bare = replace(base, seal_load_piston={}, seal_load_rod={})    # no seal loads: the level
    Xb, names_b = signature_columns("stribeck", bare, {"v_s": 0.01})
    np.testing.assert_allclose(Xb, np.column_stack(level_only))
    assert names_b == [f"{fn}:th*exp(-(v/vs)^2)*L" for fn in base.functions]


def _hanging_load_table(t, acc, m, pitch=0.0, gyro=None):
    """A table whose specific force f_L is that of a hinge accelerating by ``acc`` (n, 2)
    (gravity frame, x forward, z up) [m/s²], boom axes turned by ``pitch`` against gravity."""
    n = t.size
    c, s = np.cos(pitch), np.sin(pitch)
    fw = acc + np.array([0.0, 9.80665])                    # accelerometer sense: up at rest
    d = {"time": t, "payload_true": np.full(n, m), "payload_est": np.full(n, m),
         "tq1_meas": np.zeros(n), "tq2_meas": np.zeros(n), "tq1_model": np.zeros(n),
         "tq2_model": np.zeros(n), "denominator": np.full(n, 20.0),
         "phi_bm": np.full(n, pitch) if np.ndim(pitch) == 0 else pitch, "phi_4": np.zeros(n),
         "specific_force_x": fw[:, 0] * c - fw[:, 1] * s,
         "specific_force_z": fw[:, 0] * s + fw[:, 1] * c}
    if gyro is not None:
        d["s3_gy"] = gyro
    return ResidualTable.from_dict(d)


def test_swinging_payload_columns_are_the_hinge_force_of_an_independent_pendulum():
    """A 900-kg load on a 1.1 m rope under a hinge that shakes forward near the swing's own
    rate and bounces (0.45 and 0.8 Hz, ±0.8 m/s² and ±1.5 m/s²: a swing of ±0.5 rad).
    Independent: scipy's solve_ivp (RK45, tolerance 1e-10) for the load's angle, and the hinge
    force from Newton for the load, m·(g − p̈) with p̈ the second finite difference of its CoG
    position. The signature's columns at the true length and
    damping are that force minus the rigid load's −m·f_L, in boom axes, to 0.5 % of their RMS
    (measured 0.06–0.11 %), boom level and pitched 0.4 rad (the columns turn with it)."""
    from scipy.integrate import solve_ivp

    L, zeta, m, g = 1.1, 0.05, 900.0, 9.80665
    t = np.arange(0.0, 20.0, 0.01)
    A, B = 0.8 / (2 * np.pi * 0.45) ** 2, 1.5 / (2 * np.pi * 0.8) ** 2

    def hinge_acc(tt):
        return np.array([-A * (2 * np.pi * 0.45) ** 2 * np.sin(2 * np.pi * 0.45 * tt),
                         -B * (2 * np.pi * 0.8) ** 2 * np.sin(2 * np.pi * 0.8 * tt)])
    hinge = np.column_stack([A * np.sin(2 * np.pi * 0.45 * t), B * np.sin(2 * np.pi * 0.8 * t)])
    omega = np.sqrt(g / L)

    def rhs(tt, y):
        ax, az = hinge_acc(tt)
        gx, gz = -ax, -g - az
        return [y[1], (gx * np.cos(y[0]) + gz * np.sin(y[0])) / L - 2 * zeta * omega * y[1]]
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-12,
                    method="RK45")
    th = sol.y[0]
    cog = hinge + L * np.column_stack([np.sin(th), -np.cos(th)])
    acc_cog = np.gradient(np.gradient(cog, 0.01, axis=0), 0.01, axis=0)
    acc_h = np.array([hinge_acc(tt) for tt in t])
    dF = m * (acc_h - acc_cog)             # m(g − p̈) − m(g − a_hinge)
    inner = slice(10, -10)
    for pitch in (0.0, 0.4):
        tb = _hanging_load_table(t, acc_h, m, pitch)
        c, s = np.cos(pitch), np.sin(pitch)
        X, names = signature_columns("swinging_payload", tb, {"length": L, "zeta": zeta})
        want = np.column_stack([dF[:, 0] * c - dF[:, 1] * s, dF[:, 0] * s + dF[:, 1] * c])
        assert names == ["m*dF_x(K3)", "m*dF_z(K3)"]
        err = np.sqrt(np.mean((X[inner] - want[inner]) ** 2, axis=0))
        rms = np.sqrt(np.mean(want[inner] ** 2, axis=0))
        assert np.all(rms > 1000.0) and np.all(err < 0.005 * rms), (pitch, err, rms)


def test_swinging_payload_grid_path_gives_the_columns_entry_by_entry():
    """grid_columns (all pendulums of the grid integrated at once, with the stiffest one's step)
    gives the columns of signature_columns entry by entry (each pendulum alone, with its own
    step): two recordings, a stretch where the load is unknown (it restarts at rest after it),
    a sampling-time jitter; and on a table without f_L (the fallback)."""
    rng = np.random.default_rng(3)
    tabs = []
    for r in range(2):
        t = np.cumsum(rng.uniform(0.008, 0.012, 1500))
        acc = np.column_stack([0.8 * np.sin(2 * np.pi * 0.4 * t + r), 1.2 * np.sin(2 * np.pi * 0.9 * t)])
        tb = _hanging_load_table(t, acc, 700.0, 0.2 + 0.1 * np.sin(0.3 * t))
        p = tb.payload_true.copy()
        p[500:650] = np.nan
        tabs.append(replace(tb, payload_true=p, recording_id=np.full(t.size, r)))
    tb = ResidualTable.concat(tabs)
    sig = SIGNATURES["swinging_payload"]
    for table in (tb, replace(tb, specific_force_x=None, specific_force_z=None)):
        batch = grid_columns(sig, table)
        assert [p for p, _, _ in batch] == [dict(p) for p in sig.grid]
        for params, X, names in batch[::11]:
            Xs, ns = signature_columns(sig, table, params)
            assert names == ns
            np.testing.assert_allclose(X, Xs, rtol=1e-6, atol=1e-6 * np.abs(Xs).max())


def test_swinging_payload_turns_f_L_with_the_boom_gyro_not_the_apparent_tilt():
    """A chassis rocking on its tyres: the tilt the estimator takes from the chassis IMU's
    specific force (eq. A.14) swings ±0.25 rad at 1.2 Hz, the true pitch of the boom only
    ±0.02 rad, which the boom gyro (s3_gy) sees. The pitch the signature turns f_L with starts on
    φ_BM + tilt and then follows the true one within 0.015 rad (a first-order low-pass of 3 s
    passes 1/23 of the 1.2-Hz rocking) where φ_BM + tilt is 0.25 rad off; without the gyro it
    is φ_BM + tilt."""
    from dynweisys.gap.signatures import _boom_pitch

    t = np.arange(0.0, 30.0, 0.01)
    true = 0.3 + 0.02 * np.sin(2 * np.pi * 0.5 * t) + 0.002 * t         # boom against gravity
    apparent_tilt = 0.25 * np.sin(2 * np.pi * 1.2 * t)
    gyro = np.gradient(true, t)
    tb = _hanging_load_table(t, np.zeros((t.size, 2)), 500.0, true, gyro=gyro)
    tb = replace(tb, tilt=apparent_tilt)      # φ_BM right (the chassis level), the tilt apparent
    psi = _boom_pitch(tb)
    settled = t > 10.0
    assert np.abs(tb.phi_gravity - true)[settled].max() > 0.24
    assert abs(psi[0] - tb.phi_gravity[0]) < 1e-12
    assert np.abs(psi - true)[settled].max() < 0.015
    bare = replace(tb, imu={})
    np.testing.assert_array_equal(_boom_pitch(bare), bare.phi_gravity)


def test_swinging_payload_signature_explains_the_plants_hanging_load():
    """The plant's hanging load (MuJoCo: a hinge at the payload point, the CoG 0.8 m below) against
    the same load held rigidly, same noise (seed): the payload residual the swing adds, below 2 Hz,
    is explained by the signature (the hinge force of a pendulum driven by the estimator's own
    f_L) to R² > 0.5 at its best grid value, where the pendulum driven by φ̈_BM alone explains
    < 0.1; measured 0.57 and 0.03 (the tangential pull m·g·(θ_eq − θ) alone, turned by φ_g, the
    signature before December 20, explained 0.38). Its coefficients are the hinge force's lever,
    the machine's r_N: within 30 % of the reference loader's (2.95, 0) m; measured (−0.12, 3.64)
    here, (0.10, 2.98) and (−0.10, 2.58) on the diagnosis protocol's 1024 kg, seeds 7 and 3."""
    from dynweisys.dynamics import ChainGeometry
    from dynweisys.gap.diagnose import _lowpass_masked
    from dynweisys.gap.residuals import from_weigh_result
    from dynweisys.machine import reference_urdf
    from dynweisys.model import LoaderModel
    from dynweisys.sim import scenarios
    from dynweisys.sim.plant import Plant
    from dynweisys.weigher import Weigher

    tabs = []
    for rope in (0.8, 0.0):
        sc = scenarios.swinging_load(payload_mass=800.0, rope_length=rope, seed=1)
        rec, _ = Plant(payload=sc.payload, seed=1).run(sc)
        tabs.append(from_weigh_result(Weigher().run(rec), 800.0, rec))
    swing, rigid = tabs
    assert swing.specific_force_x is not None and np.isfinite(swing.specific_force_z).mean() > 0.95
    y = np.nan_to_num(stage_residuals(swing)["r_diff"] - stage_residuals(rigid)["r_diff"])
    ok = swing.valid & rigid.valid & (np.abs(swing.denominator) > 1.0)
    assert np.sqrt(np.mean((y / swing.denominator)[ok] ** 2)) > 40.0      # the swing matters (80 kg)
    yf = _lowpass_masked(swing, y, ok, 2.0)

    def r2(X):
        Xf = _lowpass_masked(swing, X, ok, 2.0)
        b, *_ = np.linalg.lstsq(Xf[ok], yf[ok], rcond=None)
        return 1 - np.sum((yf[ok] - Xf[ok] @ b) ** 2) / np.sum(yf[ok] ** 2), b
    new, lever = max((r2(X) for _, X, _ in grid_columns("swinging_payload", swing)),
                     key=lambda x: x[0])
    bare = replace(swing, specific_force_x=None, specific_force_z=None)
    old = max(r2(signature_columns("swinging_payload", bare, {"length": v})[0])[0]
              for v in (0.5, 0.8, 1.2))
    assert new > 0.5 and old < 0.1, (new, old)
    # the coefficients are the lever of the hinge force, r_N in K3 (the machine's J1 → J2)
    r_n = ChainGeometry.from_loader(LoaderModel(reference_urdf())).r_n
    assert abs(abs(lever[1]) - abs(r_n[0])) < 0.3 * abs(r_n[0]) and abs(lever[0]) < 0.5, (lever, r_n)


def _twin_fit(a, b, cutoff_hz=2.0):
    """What a plant effect added (table ``a``) against its twin without it (``b``): its RMS in
    kg and ``fit(X, bound=None) -> (R², coefficients)`` of columns X to the added r_diff, both
    low-passed (``bound``: |coefficient| bounds, the diagnosis's bounded least squares)."""
    from dynweisys.gap.diagnose import _bounded_quadratic, _lowpass_masked

    ok = a.valid & b.valid & (np.abs(a.denominator) > 1.0) & (np.abs(b.denominator) > 1.0)
    y = np.nan_to_num(stage_residuals(a)["r_diff"] - stage_residuals(b)["r_diff"])
    yf = _lowpass_masked(a, y, ok, cutoff_hz)

    def fit(X, bound=None):
        Xf = _lowpass_masked(a, X, ok, cutoff_hz)
        coef, *_ = np.linalg.lstsq(Xf[ok], yf[ok], rcond=None)
        if bound is not None:
            coef = _bounded_quadratic(Xf[ok].T @ Xf[ok], Xf[ok].T @ yf[ok], bound)
        return 1 - np.sum((yf[ok] - Xf[ok] @ coef) ** 2) / np.sum(yf[ok] ** 2), coef
    return float(np.sqrt(np.mean((y / a.denominator)[ok] ** 2))), fit


def test_oil_mass_signature_is_the_models_oil_torque_and_not_a_hose_force():
    """The oil-mass signature is one column, the torques the model's cylinders' oil needs
    (``Weigher.run(..., oil_torques=True)``), whose coefficient is the density. On the plant
    (oil added to the barrels, 870 kg/m³; a lift and lower, empty) against its twin without oil,
    it explains the residual the oil adds, with the density to 20 %; hose forces at the top of
    the registry's range, which the former four gravity-lever columns fitted to R² 0.99 on the
    diagnosis protocol, it explains much less, and only with a density no fluid has. Measured:
    the oil 2.7 kg RMS, R² 0.995, 964 kg/m³; the hose forces 12.7 kg, the oil column R² 0.36
    with 2 448 kg/m³, 0.25 within the bound."""
    from dynweisys.gap.residuals import from_weigh_result
    from dynweisys.gap.signatures import OIL_DENSITY_BOUND
    from dynweisys.sim import scenarios
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant
    from dynweisys.weigher import Weigher

    sc = scenarios.configuration_1(0.0, speeds=(0.09,), seed=3)
    w = Weigher()
    tabs = {}
    for name, pe in (("oil", PlantEffects().enable("oil_mass")),
                     ("hose", PlantEffects().enable(hose_forces={"j1_stiffness": 400.0, "j2_stiffness": 150.0})),
                     ("none", PlantEffects())):
        rec, _ = Plant(effects=pe, payload=sc.payload, seed=3, unit=2).run(sc, progress=False)
        tabs[name] = from_weigh_result(w.run(rec, oil_torques=True), 0.0, rec)
    X, names = signature_columns("oil_mass", tabs["none"])
    assert names == ["rho"]
    kg, fit = _twin_fit(tabs["oil"], tabs["none"])
    r2, coef = fit(X)
    print(f"oil: {kg:.1f} kg RMS, R² {r2:.3f}, density {coef[0]:.0f} kg/m³")
    assert kg > 1.0 and r2 > 0.85
    assert coef[0] == pytest.approx(870.0, rel=0.2)
    kg, fit = _twin_fit(tabs["hose"], tabs["none"])
    r2_hose, _ = fit(signature_columns("hose_forces", tabs["none"])[0])
    r2, coef = fit(X)
    r2_b, _ = fit(X, bound=np.array([OIL_DENSITY_BOUND]))
    print(f"hose: {kg:.1f} kg RMS, hose R² {r2_hose:.3f}, oil R² {r2:.3f} (density {coef[0]:.0f}), "
          f"{r2_b:.3f} within the bound")
    assert kg > 5.0 and r2_hose > 0.95
    assert r2 < 0.8 and abs(coef[0]) > OIL_DENSITY_BOUND and r2_b < 0.5


def test_imu_scale_signature_explains_the_plants_scale_errors():
    """The plant with per-axis IMU scale errors drawn in ±6 % (accelerometers and gyros) against
    the same unit without them, same noise (seed): the residual they add to a lift and lower
    with 1024 kg (46 kg RMS), below 2 Hz, is explained by the signature (sin 2θ of each moving
    IMU's own pitch × the angle sensitivities, the gyro rates × the rate sensitivities) to
    R² > 0.85, where the former columns (sin 2θ from the joint angles, no gyro terms) explain
    0.3 less; measured 0.90 and 0.47 (0.86 with the diagnosis's coefficient bound)."""
    from dynweisys.gap.residuals import from_weigh_result
    from dynweisys.gap.signatures import SENSITIVITY_ANGLES, _angle_columns, _sensor_pitch
    from dynweisys.sim import scenarios
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant
    from dynweisys.weigher import Weigher

    tabs = []
    for pe in (PlantEffects().enable(imu_scale={"scale": 0.06}), PlantEffects()):
        sc = scenarios.configuration_1(1024.0, speeds=(0.09,), seed=2)
        rec, _ = Plant(effects=pe, payload=sc.payload, seed=2, unit=2).run(sc)
        tabs.append(from_weigh_result(Weigher().run(rec, angle_sensitivities=True), 1024.0, rec))
    a, b = tabs
    added_kg, fit = _twin_fit(a, b)
    assert added_kg > 20.0       # the errors matter

    def r2(X):
        return fit(X)[0]
    new = r2(signature_columns("imu_scale", a)[0])
    pitch = _sensor_pitch(a)
    former = np.column_stack([a.tq1_model - a.tq2_model, a.load * a.denominator]
                             + [c * np.sin(2 * pitch[k])
                                for k, c in zip(SENSITIVITY_ANGLES, _angle_columns(a), strict=True)])
    old = r2(former)
    assert new > 0.85 and new > old + 0.3, (new, old)
    # within the diagnosis's bound (|ε| ≤ 0.1) the signature still explains a real ≤ 6 % scale
    # error (measured 0.86; unbounded the gyro columns fit at 0.65–0.91 in cancelling pairs)
    X, names = signature_columns("imu_scale", a)
    bounded, coef = fit(X, SIGNATURES["imu_scale"].bounds(names))
    assert bounded > 0.8 and np.all(np.abs(coef) <= 0.1 + 1e-9), (bounded, coef)


def test_imu_pitches_and_rates_come_from_each_imus_own_channels():
    """Each IMU's pitch is atan2(a_x, a_z) of its own accelerometer (below 1 Hz) and its rate its
    gyro; where its channels are missing, the angles stand in (S3: φ_g; S4: φ_g + φ_4; S2: the
    tilt; rates: φ̇_BM, φ̇_BM + φ̇_4, 0)."""
    from dynweisys.gap.signatures import _imu_pitches, _imu_rates

    t = np.arange(0.0, 20.0, 0.01)
    n = t.size
    th = 0.4 + 0.3 * np.sin(2 * np.pi * 0.05 * t)
    d = {"time": t, "payload_true": np.zeros(n), "payload_est": np.zeros(n),
         "tq1_meas": np.zeros(n), "tq2_meas": np.zeros(n), "tq1_model": np.zeros(n),
         "tq2_model": np.zeros(n), "denominator": np.full(n, 20.0), "phi_bm": th - 0.1,
         "phi_4": np.full(n, 0.2), "tilt": np.full(n, 0.05),
         "s3_ax": 9.81 * np.sin(th), "s3_az": 9.81 * np.cos(th), "s3_gy": np.gradient(th, t)}
    tb = ResidualTable.from_dict(d)
    p, w = _imu_pitches(tb), _imu_rates(tb)
    np.testing.assert_allclose(p["s3"][100:-100], th[100:-100], atol=1e-4)
    np.testing.assert_allclose(p["s4"], tb.phi_gravity + 0.2)
    np.testing.assert_allclose(p["s2"], 0.05)
    np.testing.assert_allclose(w["s3"], np.gradient(th, t))
    np.testing.assert_allclose(w["s4"], tb.dphi_bm + tb.dphi_4)
    np.testing.assert_allclose(w["s2"], 0.0)


def test_a_large_effect_in_two_blocks_is_named_as_the_near_miss(base):
    """An effect that shows in two 5-s windows only (a 0.5-Hz oscillation of 60 kg) explains most
    of the held-out residual, but the sign-flip test over two informative blocks cannot fall below
    1/4: nothing is selected, and the messages name it as coming closest, with the count of its
    blocks. The same candidates on the table without it: no such message."""
    def burst(table):
        w = (table.time % 30.0 >= 20.0) & (table.time % 30.0 < 25.0) & (table.recording_id == 1)
        col = np.where(w, np.sin(2 * np.pi * 0.5 * table.time), 0.0) * table.denominator
        return col[:, None], ["burst"]
    cands = {"burst": Signature("burst", burst, description="a burst in two 5-s windows"),
             **{k: SIGNATURES[k] for k in ("extra_boom_mass", "imu_bias", "sensor_time_lag")}}
    X, _ = burst(base)
    tb = replace(base, tq1_meas=base.tq1_meas + 60.0 * X[:, 0],
                 payload_est=base.payload_est + 60.0 * X[:, 0] / base.denominator)
    d = diagnose(tb, 2000.0, seed=0, candidates=cands)
    assert d.selected == [] and d.ranking[0].effect == "burst" and d.ranking[0].gain > 0.5
    near = [m for m in d.messages if "comes closest" in m]
    assert len(near) == 1 and near[0].startswith("burst comes closest") and "2 of the 2 time blocks" in near[0]
    clean = diagnose(base, 2000.0, seed=0, candidates=cands)
    assert not any("comes closest" in m for m in clean.messages)


def test_a_recording_the_weigher_mostly_flagged_is_named(base):
    """A recording with a known payload of which the weigher flagged 80 % (as the plant's
    swinging load once did to a whole loaded recording) is named with the reason; the diagnosis
    would otherwise just not see it. The other recordings, and the clean table, get no message."""
    valid = base.valid.copy()
    sel = np.flatnonzero(base.recording_id == 1)
    valid[sel[: int(0.8 * sel.size)]] = False
    d = diagnose(replace(base, valid=valid), 2000.0, seed=0, candidates=["extra_boom_mass"])
    msg = [m for m in d.messages if m.startswith("Recording")]
    assert len(msg) == 1 and base.recording_names[1] in msg[0]
    assert "only 20 % of its" in msg[0] and "80 % flagged by the weigher" in msg[0]
    assert not any(m.startswith("Recording") for m in
                   diagnose(base, 2000.0, seed=0, candidates=["extra_boom_mass"]).messages)
    # the benchmark keeps the message with the run and prints it under the run's line
    from dynweisys.gap.harness import BenchmarkResult, _score, print_benchmark
    run = _score("none", (), 0.5, 0, [replace(base, valid=valid)], None, 2000.0,
                 {"candidates": ["extra_boom_mass"]}, 0.0)
    assert run.warnings == msg
    lines = []
    print_benchmark(BenchmarkResult(runs=[run], names=["extra_boom_mass"]), print_fn=lines.append)
    assert f"      ! {msg[0]}" in lines


def test_background_and_noise_split_repeated_runs(base):
    """Runs of the same recordings with other noise: their mean is the error they share (here the
    base table's own payload error, known sample by sample, plus an injected extra boom mass), the
    deviations are the noise (white, 5 kg, drawn per run); both recovered within 5 %, per
    recording. Runs that do not line up sample for sample give nothing."""
    shared = inject(base, "extra_boom_mass", [1.0, -0.4], magnitude_kg=15.0, seed=2)
    rng = np.random.default_rng(0)
    runs = [replace(shared, tq1_meas=shared.tq1_meas + 5.0 * rng.standard_normal(len(base)) * base.denominator)
            for _ in range(3)]
    e = stage_residuals(shared)["e"]
    split = background_and_noise(runs)
    assert [round(b["payload_kg"]) for b in split] == [0, 1024, 306]
    assert [b["recording_id"] for b in split] == [0, 1, 2]
    for r, b in enumerate(split):
        sel = base.recording_id == r
        assert b["noise_kg"] == pytest.approx(5.0, rel=0.05)
        assert b["background_kg"] == pytest.approx(np.sqrt(np.mean(e[sel] ** 2)), rel=0.05)
        assert b["n_samples"] == sel.sum()
    low = background_and_noise(runs, lowpass_hz=2.0)     # white noise: 2 Hz of 50 Hz pass
    assert all(lo["noise_kg"] < 0.4 * b["noise_kg"] for lo, b in zip(low, split, strict=True))
    assert background_and_noise(runs[:1]) == []
    assert background_and_noise([runs[0], runs[1].subset(np.arange(len(base) - 5))]) == []


# ------------------------------------------------------------------------------ wall, registry
def test_diagnosis_never_imports_the_plant():
    def imported(node):
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        return [("." * node.level) + (node.module or "")]
    for name in ("residuals", "signatures", "diagnose", "report", "__init__", "harness"):
        tree = ast.parse((GAP / f"{name}.py").read_text())
        # anywhere in the estimator-side modules; only at module level in the harness
        nodes = (tree.body if name == "harness" else list(ast.walk(tree)))
        mods = [m for n in nodes if isinstance(n, ast.Import | ast.ImportFrom)
                for m in imported(n)]
        assert not any(m.startswith(("dynweisys.sim", "..sim")) for m in mods), (name, mods)
    # the harness does run the plant, inside a function
    assert "from dynweisys.sim.plant import Plant" in (GAP / "harness.py").read_text()


def test_register_all_fills_the_registry_slots(base):
    from dynweisys import effects

    saved = dict(effects.EFFECTS)
    try:
        names = register_all()
        assert "seal_friction" in names and "imu_noise" not in names
        e = effects.EFFECTS["inertia_error"]
        X = e.signature(base)
        np.testing.assert_allclose(X, signature_columns("inertia_error", base)[0])
        corr = e.correction([1.0, 0.0])
        np.testing.assert_allclose(corr.torque(base), base.ddphi_bm)
    finally:
        effects.EFFECTS.clear()
        effects.EFFECTS.update(saved)


def test_registry_slots_filled_when_the_diagnosis_is_loaded():
    import dynweisys.gap  # noqa: F401
    from dynweisys.effects import EFFECTS
    from dynweisys.gap.signatures import SIGNATURES

    both = [n for n in SIGNATURES if n in EFFECTS]
    assert len(both) >= 15
    assert all(EFFECTS[n].signature is not None and EFFECTS[n].correction is not None for n in both)


# ------------------------------------------------------------------------------ real plant
SLOW = pytest.mark.skipif(not os.environ.get("DYNWEISYS_SLOW"),
                          reason="real-plant simulations (≈ 1 min each); set DYNWEISYS_SLOW=1")


@pytest.fixture(scope="module")
def plant_run():
    """``run(effect) -> (Diagnosis, GroundTruth)`` on the MuJoCo plant with the benchmark's
    background (IMU noise, seal friction, line drop): the diagnosis protocol
    (:func:`~dynweisys.sim.scenarios.diagnosis_protocol`, 2 min) empty and with 1024 kg with
    ``effect`` alone at the top of the registry's range, weighed by the nominal Weigher, after
    the baseline correction of two no-effect runs (own seeds), diagnosed at 2 Hz (as
    :func:`plant_benchmark_main` with ``protocol="sweeps"``). On working cycles alone the
    gravity-lever family (extra boom mass, IMU scale, oil mass, hose forces, pressure-sensor
    gain) stays collinear: an extra boom mass was not named first there."""
    from dynweisys.gap.harness import PLANT_BACKGROUND, plant_simulator, plant_weigher
    from dynweisys.sim.scenarios import diagnosis_protocol

    def scenarios(seed):
        return [diagnosis_protocol(payload_mass=0.0, seed=seed),
                diagnosis_protocol(payload_mass=1024.0, seed=seed + 1)]
    sim, weigh = plant_simulator(scenarios, background=PLANT_BACKGROUND), plant_weigher()
    kw = {"lowpass_hz": 2.0}
    no_effect = [weigh(sim((), 0.0, s)) for s in (501, 502)]
    base = diagnose(no_effect, 2000.0, transfer_gate=False, **kw).correction  # as run_benchmark's baseline
    reference = [base.apply(t) for t in no_effect]

    def run(effect):
        out = sim((effect,), 1.0, 7)
        tb = weigh(out)
        return diagnose(base.apply(tb), 2000.0, reference=reference, **kw), out[0][1]
    return run


def _top_of_range(effect):
    from dynweisys.effects import get_effect
    return {q.field: q.high for q in get_effect(effect).parameters}   # magnitude 1


@pytest.mark.slow
@SLOW
def test_plant_sensor_time_lag_named_first_and_sized(plant_run):
    """The IMU bus delay alone is named first and the fitted lag (the coefficient of
    Σ L·dF/dt) is the plant's delay to 20 % (measured: 0.059 s for 0.060 s)."""
    d, _ = plant_run("sensor_time_lag")
    assert d.selected and d.selected[0] == "sensor_time_lag", (d.selected, d.top[:3])
    lag = d.magnitudes[0]["coefficients"]["sum L*dF/dt"]
    assert lag == pytest.approx(_top_of_range("sensor_time_lag")["imu_delay"], rel=0.2)


@pytest.mark.slow
@SLOW
def test_plant_extra_boom_mass_named_first_and_sized(plant_run):
    """An extra boom mass alone is named first, and the fitted coefficients of the specific
    force at J1 give its static moment m·|r| about J1 (K3's origin) to 20 %. It failed while the
    inertia error was a superset of its columns (named as the inertia error) and passes since
    the two signatures differ by the parts behind J2 (run on December 21 around 11:00 UTC; the figure
    is printed with ``-s``)."""
    d, _ = plant_run("extra_boom_mass")
    assert d.selected and d.selected[0] == "extra_boom_mass", (d.selected, d.top[:3])
    p = _top_of_range("extra_boom_mass")
    c = d.magnitudes[0]["coefficients"]
    fitted = float(np.hypot(c["f_J1,z"], c["f_J1,x"]))
    print(f"extra boom mass: static moment {fitted:.1f} kg·m for {p['mass'] * np.hypot(p['x'], p['z']):.1f}")
    assert fitted == pytest.approx(p["mass"] * np.hypot(p["x"], p["z"]), rel=0.2)


@pytest.mark.slow
@SLOW
def test_plant_hose_forces_named_first_and_sized(plant_run):
    """Hose forces alone (joint springs at the top of the registry's range) are named first,
    and the coefficients of φ_BM and φ_4 are the spring rates at J1 and J2 to 20 % (r_diff =
    ΔTQ1 − ΔTQ2: ±k1 and ∓k2). While the oil mass had four free gravity-lever columns, they
    took the hose forces on seeds 11, 12 and 13 of the plant benchmark."""
    d, _ = plant_run("hose_forces")
    assert d.selected and d.selected[0] == "hose_forces", (d.selected, d.top[:3])
    p = _top_of_range("hose_forces")
    c = d.magnitudes[0]["coefficients"]
    print(f"hose forces: {c['phi_bm']:.0f} / {c['phi_4']:.0f} N m/rad for "
          f"{p['j1_stiffness']:.0f} / {p['j2_stiffness']:.0f}")
    assert np.sign(c["phi_bm"]) == -np.sign(c["phi_4"])
    assert abs(c["phi_bm"]) == pytest.approx(p["j1_stiffness"], rel=0.2)
    assert abs(c["phi_4"]) == pytest.approx(p["j2_stiffness"], rel=0.2)


@pytest.mark.slow
@SLOW
def test_plant_imu_misalignment_named_first_and_sized(plant_run):
    """IMUs mounted off (drawn per sensor at the top of the registry's spread) are named first;
    the fitted angle errors' change against the no-effect runs (``reference``) is the drawn
    mounting angles about y to 20 % of the largest: the frame IMU S2 and the boom IMU S3 move
    φ_BM (+δ2 − δ3), the boom IMU turns the gravity direction (+δ3), signs as found by
    re-weighing turned recordings (``test_angle_sensitivities_predict_a_mounting_error``).

    The coefficients themselves are off by more than that, and were an ``xfail`` until
    December 22: φ_BM 0.0751 rad for 0.0610 and the gravity direction −0.0333 for −0.0206. The
    no-effect runs put +0.0073 and −0.0070 on the same columns (the background's projection,
    :func:`~dynweisys.gap.diagnose.reference_fit`), and the change is 0.0679 and −0.0264. What
    is left is the effect's own: fitted on its twin difference alone (scratch scripts) the
    loaded recording gives 0.0672 and −0.0266 and the empty one 0.0621 and −0.0213; with the
    tilts about x and z set to 0 the loaded one still gives 0.0651 and −0.0248."""
    d, truth = plant_run("imu_misalignment")
    assert d.selected and d.selected[0] == "imu_misalignment", (d.selected, d.top[:3])
    mis = {k: v["misalignment"][1] for k, v in truth.meta["imu_params"].items()}
    m = d.magnitudes[0]
    keys = ("d/dphi_bm", "d/dgravity")
    fitted = np.array([m["coefficients"][k] for k in keys])
    change = np.array([m["change"][k] for k in keys])
    expected = np.array([mis["S2"] - mis["S3"], mis["S3"]])
    sign = np.sign(change @ expected)   # the plant's rotation sense against the test's
    print(f"IMU misalignment: phi_bm {sign * fitted[0]:+.4f} rad (change {sign * change[0]:+.4f}) "
          f"for {expected[0]:+.4f}, gravity direction {sign * fitted[1]:+.4f} (change "
          f"{sign * change[1]:+.4f}) for {expected[1]:+.4f}; selected {d.selected}")
    np.testing.assert_allclose(sign * change, expected, atol=0.2 * np.max(np.abs(expected)))


def test_cli_passes_the_plant_benchmark_options(monkeypatch):
    """``dynweisys benchmark --gap plant`` hands protocol, cycles, jobs and twins through."""
    import dynweisys.gap.harness as harness
    from dynweisys.cli import main

    seen = {}
    monkeypatch.setattr(harness, "plant_benchmark_main", lambda **kw: seen.update(kw))
    assert main(["benchmark", "--gap", "plant", "--quick", "--cycles", "4", "--jobs", "2",
                 "--protocol", "both", "--no-twins"]) == 0
    assert (seen["cycles"], seen["jobs"], seen["protocol"], seen["twins"]) == (4, 2, "both", False)
    assert seen["effects"] and seen["n_null"] == 1


def test_cli_diagnose_takes_a_payload_per_recording(monkeypatch, capsys):
    """``dynweisys diagnose A B --payload 0 1024``: one known payload per recording, in their
    order (the payload-transfer test needs two levels); one value is for all; any other count
    is refused before anything is weighed."""
    import dynweisys.gap.report as report
    from dynweisys.cli import main

    seen = []
    monkeypatch.setattr(report, "diagnose_main", lambda recs, m, c, payload, out, **kw: seen.append((recs, payload)))
    assert main(["diagnose", "empty.csv", "loaded.csv", "--payload", "0", "1024", "-o", "x"]) == 0
    assert seen[-1] == (["empty.csv", "loaded.csv"], [0.0, 1024.0])
    assert main(["diagnose", "a.csv", "b.csv", "--payload", "500"]) == 0
    assert seen[-1] == (["a.csv", "b.csv"], 500.0)
    assert main(["diagnose", "a.csv", "b.csv", "c.csv", "--payload", "0", "1024"]) == 2
    assert "one per recording (3), got 2" in capsys.readouterr().err and len(seen) == 2
    # reference recordings with their payloads go through; without them, refused
    kws = []
    monkeypatch.setattr(report, "diagnose_main", lambda recs, m, c, payload, out, **kw: kws.append(kw))
    assert main(["diagnose", "a.csv", "--payload", "0", "--reference", "r0.csv", "r1.csv",
                 "--reference-payload", "0", "1024"]) == 0
    assert kws[-1]["reference"] == ["r0.csv", "r1.csv"] and kws[-1]["reference_payload"] == [0.0, 1024.0]
    assert main(["diagnose", "a.csv", "--payload", "0", "--reference", "r0.csv"]) == 2
    assert main(["diagnose", "a.csv", "--payload", "0", "--reference-payload", "0"]) == 2
    assert main(["diagnose", "a.csv", "--payload", "0", "--reference", "r0.csv", "r1.csv", "r2.csv",
                 "--reference-payload", "0", "1024"]) == 2
    assert "--reference needs --reference-payload" in capsys.readouterr().err and len(kws) == 1


def test_plant_benchmark_protocol_is_checked():
    """An unknown recording protocol is refused before anything is simulated."""
    from dynweisys.gap.harness import plant_benchmark_main

    with pytest.raises(ValueError, match="protocol"):
        plant_benchmark_main(protocol="zigzag", effects=[], n_null=0, baseline_runs=0, print_fn=lambda *a: None)


def test_payload_transfer_tells_a_constant_effect_from_a_payload_proportional_one():
    """_transfer_sse: columns whose coefficients are the same for every known payload predict one
    payload level from a fit on the other (error ≈ the noise); a surrogate whose fit must change
    with the payload does not. _parsimonious then picks the one that transfers among candidates
    within 10 % of the best gain, although the surrogate's gain is higher."""
    from dynweisys.gap.diagnose import CandidateScore, _parsimonious, _transfer_sse

    rng = np.random.default_rng(0)
    n = 400
    phi = np.concatenate([np.linspace(-0.6, 0.9, n)] * 2)
    m = np.repeat([0.0, 1024.0], n)
    true_cols = np.column_stack([np.cos(phi), np.sin(phi)])  # an extra mass: payload-independent
    y = true_cols @ np.array([3.0, -1.0]) + rng.normal(0.0, 0.05, 2 * n)
    surrogate = np.column_stack([np.cos(phi) * (1.0 + m / 300.0), m / 1024.0])  # ∝ the model torque
    assert _transfer_sse(y, true_cols, m) < 0.1 * _transfer_sse(y, surrogate, m)
    scores = [CandidateScore("imu_scale", {}, 0.423, 1e-4, True, 2),
              CandidateScore("extra_boom_mass", {}, 0.413, 1e-4, True, 2),
              CandidateScore("stribeck", {}, 0.20, 1e-4, True, 1)]
    gains = {"imu_scale": np.full(12, 0.05), "extra_boom_mass": np.full(12, 0.04), "stribeck": np.full(12, 0.02)}
    assert _parsimonious(scores, gains) == "imu_scale"  # the one-standard-error rule alone
    transfer = {"imu_scale": 3.5, "extra_boom_mass": 2.85, "stribeck": 1.0}
    assert _parsimonious(scores, gains, transfer) == "extra_boom_mass"  # stribeck is not near the best gain


def test_a_candidate_that_does_not_transfer_between_payloads_is_not_added(tmp_path):
    """After a first effect, a candidate that fits the time blocks only with a coefficient that
    changes with the payload (a fit on one payload level mispredicts the other) is not
    selected, although it is significant: an effect is a physical constant, the same with and
    without a test weight (:attr:`CandidateScore.transfers`; the default ``transfer_gate``).
    Without the gate it is added second, flagged."""
    from dynweisys.gap.signatures import Signature

    tb = synthetic_table(seed=4, n_recordings=4, duration=60.0, payloads=(0.0, 1024.0))
    pg = tb.phi_bm + tb.tilt
    shape = (tb.phi_bm - tb.phi_bm.mean()) ** 2           # a payload-independent left-over
    y_extra = 300.0 * np.cos(pg) + 120.0 * np.sin(pg) + 2000.0 * shape   # [N m]
    tb = replace(tb, tq1_meas=tb.tq1_meas + y_extra)
    m = tb.load

    def mass(table):
        return np.column_stack([np.cos(pg), np.sin(pg)]), ["cos", "sin"]

    def mixed(table):   # the left-over's shape, scaled with the payload: 2000 empty, 453 loaded
        return shape[:, None] * (1.0 + m / 300.0)[:, None], ["shape*(1+m/300)"]

    cands = {"mass": Signature("mass", mass), "mixed": Signature("mixed", mixed)}
    d = diagnose(tb, 2000.0, candidates=cands)
    assert d.selected == ["mass"]
    step2 = {c.effect: c for c in d.steps[1]}
    assert step2["mixed"].significant and not step2["mixed"].transfers
    ungated = diagnose(tb, 2000.0, candidates=cands, transfer_gate=False)
    assert ungated.selected == ["mass", "mixed"] and not ungated.steps[1][0].transfers
    text = write_report(d, tmp_path / "rep").read_text()   # the report says why it was left out
    assert "else it is not selected" in text and "| 2 | mixed |" in text
    row = next(r for r in text.splitlines() if r.startswith("| 2 | mixed |"))
    assert row.rstrip(" |").endswith("no")


def test_cross_validation_does_not_extrapolate_nearly_collinear_columns():
    """Two columns that are one up to 1e-5 in the training blocks and differ in a held-out block
    (the bucket's piston- and rod-seal friction columns of a fold that held out the bucket sweep):
    without the ridge the fold fits the noise along their difference and extrapolates it onto
    the held-out block (out-of-fold RMS error 1.1, measured, against noise 0.1); with it the
    held-out error stays at the noise."""
    import importlib

    dg = importlib.import_module("dynweisys.gap.diagnose")
    rng = np.random.default_rng(1)
    n = 1000
    t = np.arange(n) * 0.01
    u = np.sin(2 * np.pi * 0.3 * t)
    v = rng.normal(size=n)
    blocks = np.arange(n) // 100
    w = np.where(blocks == 3, 1e3, 1.0)          # block 3: where the two really differ
    X = np.column_stack([u, u + 1e-5 * v * w])
    y = u + rng.normal(0.0, 0.1, n)
    ub = np.unique(blocks)
    folds = [(np.flatnonzero(~np.isin(blocks, ub[k::5])), np.flatnonzero(np.isin(blocks, ub[k::5])))
             for k in range(5)]
    pred, _ = dg._CrossValidator(y, folds).predict([X])
    assert np.sqrt(np.mean((y - pred) ** 2)) < 0.15
    # the plain solve of the same fold does extrapolate (the case the ridge is for)
    tr, te = folds[3]
    b, *_ = np.linalg.lstsq(X[tr], y[tr], rcond=None)
    assert np.sqrt(np.mean((y[te] - X[te] @ b) ** 2)) > 1.0


def test_elimination_keeps_the_effect_that_transfers_between_payloads():
    """_swap_pass: of two selected candidates that each alone fit the time blocks about as well
    as both, the elimination drops the one whose remaining partner predicts each payload level
    from a fit on the other; without the payload-transfer test it keeps the surrogate, whose
    blocks fit a hair better. (The transfer errors are given here: a surrogate that fits the
    pooled blocks this well transfers under :func:`_transfer_sse`, see the next test.)"""
    import importlib

    dg = importlib.import_module("dynweisys.gap.diagnose")
    rng = np.random.default_rng(0)
    n = 600
    phi = np.concatenate([np.linspace(-0.6, 0.9, n)] * 2)
    m = np.repeat([0.0, 1024.0], n)
    g = np.cos(phi)
    y = 3.0 * g + rng.normal(0.0, 0.05, 2 * n)
    a = dg._Design("mass", {}, (g + 5e-4 * np.sin(7 * phi))[:, None], ["a"])
    b = dg._Design("scaled", {}, np.column_stack([g * (1 + m / 300), m / 1024 * g]), ["b1", "b2"])
    blocks = np.arange(2 * n) // 50
    ub = np.unique(blocks)
    folds = [(np.flatnonzero(~np.isin(blocks, ub[k::5])), np.flatnonzero(np.isin(blocks, ub[k::5])))
             for k in range(5)]
    cv = dg._CrossValidator(y, folds)
    designs = {"mass": [a], "scaled": [b]}

    def transfer(ds):
        return 1.0 if [d.name for d in ds] == ["mass"] else 10.0

    assert [d.name for d in dg._swap_pass(cv, y, blocks, [a, b], designs)] == ["scaled"]
    assert [d.name for d in dg._swap_pass(cv, y, blocks, [a, b], designs, transfer)] == ["mass"]


def test_payload_transfer_predicts_the_lighter_payload_from_the_heavier():
    """_transfer_sse: a gravity-magnitude (IMU scale) error adds s·(TQ_model + m·D) to the
    residual, fitted by the columns TQ_model and m·D. Fitted on the loaded level, it predicts
    the empty one (error ≈ the noise). The other way round, the fit on the empty loader gives
    m·D (which vanishes there) a coefficient of 0 and mispredicts the loaded level: the
    two-way test held that against every payload-scaled signature. A candidate whose
    coefficient has to change with the payload still does not transfer."""
    import importlib

    dg = importlib.import_module("dynweisys.gap.diagnose")
    rng = np.random.default_rng(3)
    n = 500
    phi = np.concatenate([np.linspace(-0.6, 0.9, n)] * 2)
    m = np.repeat([0.0, 1024.0], n)
    tq_model = 2.0e4 * np.cos(phi)
    den = 30.0 * np.cos(phi + 0.3)
    noise = 20.0
    y = -0.01 * (tq_model + m * den) + rng.normal(0.0, noise, 2 * n)
    X = np.column_stack([tq_model, m * den])
    sse = dg._transfer_sse(y, X, m)
    assert sse < 1.3 * n * noise ** 2          # n empty samples predicted at the noise
    empty = m == 0   # upward: the fit on the empty level alone gives m·D 0
    b0 = np.linalg.lstsq(X[empty], y[empty], rcond=None)[0]
    assert np.sum((y[~empty] - X[~empty] @ b0) ** 2) > 100 * n * noise ** 2
    wrong = (tq_model * (1.0 + m / 300.0))[:, None]   # one coefficient for both: it must change
    assert dg._transfer_sse(y, wrong, m) > 10 * sse


def test_misalignment_uses_the_angle_sensitivities_and_its_correction_needs_them(base):
    """With the Weigher's angle sensitivities in the table the IMU misalignment signature is one
    column per angle (∂N/∂θ − m·∂D/∂θ); a correction fitted on those columns refuses a table
    without them with a clear message instead of a shape error."""
    from dynweisys.gap.signatures import SENSITIVITY_ANGLES, Correction, CorrectionTerm

    rng = np.random.default_rng(5)
    sens = {f"{k}_{a}": rng.normal(size=len(base)) for k in ("num", "den") for a in SENSITIVITY_ANGLES}
    tb = replace(base, sensitivity=sens)
    X, names = signature_columns("imu_misalignment", tb)
    assert names == ["d/dphi_bm", "d/dphi_4", "d/dgravity"]
    np.testing.assert_allclose(X[:, 0], sens["num_phi_bm"] - tb.load * sens["den_phi_bm"])
    corr = Correction((CorrectionTerm("imu_misalignment", {}, np.array([1e-3, 0.0, -2e-3]), tuple(names)),))
    np.testing.assert_allclose(corr.torque(tb), 1e-3 * X[:, 0] - 2e-3 * X[:, 2])
    with pytest.raises(ValueError, match="angle sensitivities"):
        corr.torque(base)


def test_pressure_offsets_vanish_where_a_sensor_reads_its_range_floor(base):
    """A pressure sensor's offset shows only where the sensor reads above its range floor (a
    cavitating rod side under a 0–250 bar sensor reads 0 bar whatever its offset). Offsets
    injected by hand that way (A_A·o_A − A_B·o_B through the boom's difference lever, without
    the rod side's share where it reads 0) are the signature's columns to 1e-9, the floor
    column's coefficient A_B·o_B; one constant per function alone leaves much of them. A
    correction fitted with the floor column applies to a table whose sensors never reach
    their floor (the column is zero there), and one fitted without it to a table with it."""
    from dynweisys.gap.signatures import Correction, CorrectionTerm, range_floor_mask

    lower = np.nan_to_num(base.stroke_velocity["boom"]) < -0.02     # lowering: rod side at 0 bar
    pr = dict(base.pressure)
    pr["p_boom_b"] = np.where(lower, 0.0, pr["p_boom_b"])
    tb = replace(base, pressure=pr)
    assert 0.05 < lower.mean() < 0.5
    np.testing.assert_array_equal(range_floor_mask(tb.pressure["p_boom_b"]), lower)
    assert range_floor_mask(base.pressure["p_boom_b"]) is None          # never at its lowest
    a_a, a_b = 2 * np.pi * 0.04 ** 2, 2 * np.pi * (0.04 ** 2 - 0.025 ** 2)   # synthetic_table's
    o_a, o_b = 0.5e5, 0.8e5
    r = (a_a * o_a - a_b * o_b * ~lower) * 0.4                        # lever_j1_boom, no J2 lever
    X, names = signature_columns("pressure_sensor_errors", tb)
    assert names == ["boom:L", "boom:floor_b*L", "bucket:L", "TQ_model+m*D"]
    b, *_ = np.linalg.lstsq(X, r, rcond=None)
    np.testing.assert_allclose(X @ b, r, atol=1e-9 * np.abs(r).max())
    assert b[1] == pytest.approx(a_b * o_b, rel=1e-6)
    # the synthetic levers are constants (0.4 boom, −0.25 bucket): only their sum is determined
    assert 0.4 * b[0] - 0.25 * b[2] == pytest.approx(0.4 * (a_a * o_a - a_b * o_b), rel=1e-6)
    one = X[:, [0, 2, 3]]                   # one constant per function (before December 22)
    res = r - one @ np.linalg.lstsq(one, r, rcond=None)[0]
    assert 1 - np.sum(res ** 2) / np.sum((r - r.mean()) ** 2) < 0.5
    with_floor = Correction((CorrectionTerm("pressure_sensor_errors", {}, b, tuple(names)),))
    Xb, nb = signature_columns("pressure_sensor_errors", base)
    assert nb == ["boom:L", "bucket:L", "TQ_model+m*D"]
    np.testing.assert_allclose(with_floor.torque(base), Xb @ b[[0, 2, 3]], rtol=1e-12)
    without = Correction((CorrectionTerm("pressure_sensor_errors", {}, b[[0, 2, 3]], tuple(nb)),))
    np.testing.assert_allclose(without.torque(tb), X[:, [0, 2, 3]] @ b[[0, 2, 3]], rtol=1e-12)
    odd = Correction((CorrectionTerm("pressure_sensor_errors", {}, b[:3], ("boom:L", "x", "y")),))
    with pytest.raises(ValueError, match="fitted on columns"):
        odd.torque(tb)


def test_oil_mass_uses_the_models_oil_torques_and_its_correction_needs_them(base):
    """With the Weigher's oil torques the oil-mass signature is their difference at J1 − J2
    (coefficient: the density); without them the four gravity-lever columns of before, and a
    correction fitted on the oil column refuses such a table with a message that says why."""
    from dynweisys.gap.signatures import Correction, CorrectionTerm

    rng = np.random.default_rng(6)
    j1, j2 = rng.normal(size=len(base)), rng.normal(size=len(base))
    tb = replace(base, oil_torque_j1=j1, oil_torque_j2=j2)
    X, names = signature_columns("oil_mass", tb)
    assert names == ["rho"]
    np.testing.assert_allclose(X[:, 0], j1 - j2)
    assert len(signature_columns("oil_mass", base)[1]) == 2 * len(base.functions)
    corr = Correction((CorrectionTerm("oil_mass", {}, np.array([870.0]), ("rho",)),))
    np.testing.assert_allclose(corr.torque(tb), 870.0 * (j1 - j2))
    with pytest.raises(ValueError, match="oil torques"):
        corr.torque(base)


def test_imu_bias_signature_explains_a_gyro_offset(plant_lift):
    """End to end: a constant offset on the frame gyro (re-weighed through the position
    observer, the stroke velocities and the friction compensation) changes the difference-torque
    residual, and the imu_bias signature from the table of the undisturbed recording explains the
    change (R² > 0.95, measured 0.98); its angle columns alone explain much less (measured 0.3):
    the rate columns carry the creep the friction compensation takes for real."""
    from dynweisys.gap.residuals import from_weigh_result
    from dynweisys.gap.signatures import SENSITIVITY_ANGLES
    from dynweisys.weigher import Weigher

    rec, _ = plant_lift
    w = Weigher()
    ch = dict(rec.channels)
    ch["s2_gy"] = np.asarray(ch["s2_gy"], float) + 2.0e-3
    t0 = from_weigh_result(w.run(rec, angle_sensitivities=True), 1024.0, rec)
    t1 = from_weigh_result(w.run(replace(rec, channels=ch)), 1024.0, rec)
    dr = stage_residuals(t1)["r_diff"] - stage_residuals(t0)["r_diff"]
    X, names = signature_columns("imu_bias", t0)
    assert names[-2:] == ["d/ddphi_bm", "d/ddphi_4"] and X.shape[1] == 2 * len(SENSITIVITY_ANGLES) + 2
    ok = np.isfinite(dr) & t0.valid & t1.valid
    assert ok.sum() > 500 and np.sqrt(np.mean(dr[ok] ** 2)) > 100.0

    def r2(A):
        b, *_ = np.linalg.lstsq(A[ok], dr[ok], rcond=None)
        res = dr[ok] - A[ok] @ b
        return 1 - res @ res / (dr[ok] @ dr[ok])
    full, angles_only = r2(X), r2(X[:, :-2])
    assert full > 0.95 and angles_only < 0.8 * full, (full, angles_only)
    without = replace(t0, sensitivity={k: v for k, v in t0.sensitivity.items() if "dphi" not in k})
    assert signature_columns("imu_bias", without)[1] == names[:-2]


def test_plant_simulator_draws_background_effects_stronger_than_their_default(monkeypatch):
    """An effect that is also in the background (always on at its default) is withheld as a
    stronger one: each parameter from its default toward the end that strengthens it (a longer,
    narrower sensor line; more seal friction); other effects across the registry's range. The
    background's own switches stay on in every run."""
    import dynweisys.sim.plant as plant_mod
    from dynweisys.effects import get_effect
    from dynweisys.gap.harness import PLANT_BACKGROUND, plant_simulator

    seen = []

    class FakePlant:
        def __init__(self, effects=None, **kw):
            seen.append(effects)

        def run(self, sc):
            return ("recording", "truth")
    monkeypatch.setattr(plant_mod, "Plant", FakePlant)
    sim = plant_simulator(lambda seed: object(), background=PLANT_BACKGROUND)
    for u in (0.0, 0.5, 1.0):
        sim(("line_pressure_drop",), u, 3)
        ld = seen[-1].line_pressure_drop
        p_len = get_effect("line_pressure_drop").parameter("sensor_line_length")
        p_dia = get_effect("line_pressure_drop").parameter("sensor_line_diameter")
        assert ld.sensor_line_length == pytest.approx(p_len.default + u * (p_len.high - p_len.default))
        assert ld.sensor_line_diameter == pytest.approx(p_dia.default + u * (p_dia.low - p_dia.default))
        assert seen[-1].seal_friction.enabled and seen[-1].imu_noise.enabled
        sim(("extra_boom_mass",), u, 3)
        mass = get_effect("extra_boom_mass").parameter("mass")
        assert seen[-1].extra_boom_mass.mass == pytest.approx(mass.low + u * (mass.high - mass.low))


def test_boom_mass_signatures_are_pinocchios_torque_of_a_mass_on_the_boom():
    """A point mass bolted to the boom changes the full model's TQ1 − TQ2 (Pinocchio's RNEA over
    the URDF tree, reduced through the closures; random poses, joint rates and accelerations,
    chassis motions in the plane) by [r × m·f(r)]_y = −m·r_x·f_z + m·r_z·f_x + m|r|²·ω̇, f and ω̇
    the boom's motion at J1 (eq. 2.16, 4.23): the extra-boom-mass columns with coefficients
    (−m·r_x, m·r_z, m|r|²), to rounding. The inertia error has the same three and the
    solver's denominator D (the mass of the parts behind J2)."""
    from types import SimpleNamespace

    import pinocchio as pin

    from dynweisys.dynamics import BaseMotion, ChainGeometry, boom_motion_from_base, model_torques
    from dynweisys.model import LoaderModel

    lm, lm2 = LoaderModel(), LoaderModel()
    m, r = 40.0, np.array([1.3, 0.0, 0.4])
    jid = lm2.model_ff.getJointId(lm2.spec.j1)
    lm2.model_ff.inertias[jid] = lm2.model_ff.inertias[jid] + pin.Inertia(m, r, np.zeros((3, 3)))
    chain = ChainGeometry.from_loader(lm)
    rng = np.random.default_rng(3)
    rows, dtq = [], []
    for _ in range(12):
        pb, p4 = rng.uniform(-0.5, 0.4), rng.uniform(-0.3, 0.6)
        q = lm.solve(pb, p4)
        qd, qdd = rng.normal(0, 0.3, 2), rng.normal(0, 2.0, 2)
        base = BaseMotion(np.array([rng.normal(0, 2), 0.0, 9.81 + rng.normal(0, 2)]),
                          np.array([0.0, rng.normal(0, 0.3), 0.0]), np.array([0.0, rng.normal(0, 2), 0.0]))
        t1, t2 = model_torques(lm, q, qd, qdd, base)
        u1, u2 = model_torques(lm2, q, qd, qdd, base)
        dtq.append((u1 - u2) - (t1 - t2))
        bm = boom_motion_from_base(chain, base, pb, qd[0], qdd[0])
        rows.append(SimpleNamespace(boom_specific_force_x=np.atleast_1d(bm.specific_force[0]),
                                    boom_specific_force_z=np.atleast_1d(bm.specific_force[2]),
                                    boom_domega=np.atleast_1d(bm.domega[1]),
                                    denominator=np.atleast_1d(rng.normal(0, 3))))
    X = np.vstack([SIGNATURES["extra_boom_mass"].columns(t)[0] for t in rows])
    expect = X @ np.array([-m * r[0], m * r[2], m * (r @ r)])
    assert np.allclose(dtq, expect, rtol=1e-9, atol=1e-7 * np.max(np.abs(dtq)))
    Xi = np.vstack([SIGNATURES["inertia_error"].columns(t)[0] for t in rows])
    assert np.array_equal(Xi[:, :3], X)
    assert np.array_equal(Xi[:, 3], np.concatenate([t.denominator for t in rows]))


def test_plant_tables_carry_the_gyro_rates_and_the_boom_motion():
    """On the plant (a working cycle with its drive over bumps, empty; 80 kg at (2.6, 0.5) m on
    the boom against the same unit without it), the residual table's joint rates are the
    Weigher's gyro differences, the plant's true rates to rounding (finite differences of the
    observer's angles were off by 0.087 rad/s in φ̇_4), and the extra boom mass' columns,
    the specific force at J1 and the boom's angular acceleration from the Weigher's boom motion,
    explain what the mass adds below 2 Hz better than gravity alone (measured R² 0.996 against
    0.951) and give its static moment m·|r| to 5 % (measured 207 kg·m for 212; 215 with the first
    moment alone) and its inertia about J1 to 20 % (measured 621 kg·m² for m|r|² = 561; the
    plant's block adds 0.9)."""
    from dynweisys.gap.residuals import from_weigh_result
    from dynweisys.sim import scenarios
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant
    from dynweisys.weigher import Weigher

    mass, x, z = 80.0, 2.6, 0.5
    tabs, truth = [], None
    for pe in (PlantEffects().enable(extra_boom_mass={"mass": mass, "x": x, "z": z}), PlantEffects()):
        sc = scenarios.working_cycle(payload_mass=0.0, cycles=1, seed=2)
        rec, tr = Plant(effects=pe, payload=sc.payload, terrain=sc.terrain, seed=2, unit=2).run(sc)
        tabs.append(from_weigh_result(Weigher().run(rec), 0.0, rec))
        truth = tr if truth is None else truth
    a, b = tabs
    tt = np.asarray(truth.time)
    w4 = np.interp(a.time, tt, np.asarray(truth.channels["phi_4_rate"], float))
    assert np.sqrt(np.mean((a.dphi_4 - w4) ** 2)) < 1e-9
    assert np.sqrt(np.mean((np.gradient(a.phi_4, a.time) - w4) ** 2)) > 0.01
    assert a.boom_specific_force_x is not None and a.boom_domega is not None
    added_kg, fit = _twin_fit(a, b)
    assert added_kg > 40.0       # the mass matters
    new, coef = fit(signature_columns("extra_boom_mass", a)[0])
    old, _ = fit(signature_columns("extra_boom_mass", replace(a, boom_specific_force_x=None,
                                                              boom_domega=None))[0])
    assert new > 0.95 and new > old + 0.01, (new, old)
    assert float(np.hypot(*coef[:2])) == pytest.approx(mass * np.hypot(x, z), rel=0.05)
    assert coef[2] == pytest.approx(mass * (x * x + z * z), rel=0.2)


def test_bounded_fit_is_the_constrained_least_squares_of_an_independent_optimiser():
    """_bounded_quadratic (bounded-variable least squares on the Cholesky factor of the Gram
    matrix) against L-BFGS-B on ‖Xb − y‖² with the same box; inside the box the plain solution."""
    import importlib

    from scipy.optimize import minimize

    dg = importlib.import_module("dynweisys.gap.diagnose")
    rng = np.random.default_rng(4)
    X = rng.normal(size=(400, 4)) @ np.array([[1, 0.9, 0, 0], [0, 0.4, 0, 0], [0, 0, 1, 0.2],
                                              [0, 0, 0, 1.0]])
    y = X @ np.array([0.8, -0.5, 0.05, 2.0]) + rng.normal(0, 0.1, 400)
    bound = np.array([0.1, 0.1, 0.1, np.inf])
    b = dg._bounded_quadratic(X.T @ X, X.T @ y, bound)
    ref = minimize(lambda c: np.sum((X @ c - y) ** 2), np.zeros(4),
                   jac=lambda c: 2 * X.T @ (X @ c - y), method="L-BFGS-B",
                   bounds=[(-0.1, 0.1)] * 3 + [(None, None)], options={"ftol": 1e-15, "gtol": 1e-12})
    assert np.all(np.abs(b[:3]) <= 0.1 + 1e-12)
    np.testing.assert_allclose(b, ref.x, atol=1e-5)
    wide = dg._bounded_quadratic(X.T @ X, X.T @ y, np.full(4, 10.0))
    np.testing.assert_allclose(wide, np.linalg.lstsq(X, y, rcond=None)[0], atol=1e-9)
    # a singular Gram matrix (a column twice) takes the eigenvalue path to the same fit
    X2 = np.column_stack([X, X[:, 3]])
    b2 = dg._bounded_quadratic(X2.T @ X2, X2.T @ y, np.append(bound, np.inf))
    np.testing.assert_allclose(X2 @ b2, X @ ref.x, atol=1e-4)


def test_cross_validation_fits_a_bounded_design_within_its_bound():
    """A design whose coefficient is bounded at 0.1 (Signature.coef_bound) cannot take up a
    residual it fits only at 0.8: every fold's fit, the joint fit and the held-out prediction
    stay at the bound; the same columns unbounded take it all."""
    import importlib

    dg = importlib.import_module("dynweisys.gap.diagnose")
    rng = np.random.default_rng(2)
    n = 1000
    x = np.sin(np.linspace(0, 40, n))
    y = 0.8 * x + rng.normal(0, 0.05, n)
    blocks = np.arange(n) // 100
    ub = np.unique(blocks)
    folds = [(np.flatnonzero(~np.isin(blocks, ub[k::5])), np.flatnonzero(np.isin(blocks, ub[k::5])))
             for k in range(5)]
    cv = dg._CrossValidator(y, folds)
    free = dg._Design("free", {}, x[:, None], ["c"])
    held = dg._Design("held", {}, x[:, None], ["c"], np.array([0.1]))
    assert cv.fit_all([free])[0][0] == pytest.approx(0.8, abs=0.01)
    assert cv.fit_all([held])[0][0] == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(cv.predict([held])[0], 0.1 * x, atol=1e-9)
    np.testing.assert_allclose(cv.cv_candidate([], [held]), 0.1 * x, atol=1e-9)
    # next to an unbounded array the bound holds for its own column only
    b = cv.fit_all([np.ones((n, 1)), held])[0]
    assert b[1] == pytest.approx(0.1, abs=1e-9)


def test_a_gravity_scale_beyond_any_imu_goes_to_the_pressure_gain_and_the_bound_is_said(base):
    """The same column, TQ_model + m·D, is the IMU scale error (bounded at 0.1) and the
    pressure sensors' gain (unbounded). A 3 % scale is named as the IMU scale error at its size;
    a 30 % one, which no IMU has, as the sensor gain; the IMU scale alone then fits at its bound
    and the diagnosis says so."""
    from dynweisys.gap.signatures import IMU_SCALE_BOUND

    col = base.tq1_model - base.tq2_model + base.load * base.denominator

    def scaled(s):       # the model and D computed with gravity ×(1 + s): r_diff − s·col
        tb = inject(base, "imu_scale", [-s])
        np.testing.assert_allclose(np.nan_to_num(stage_residuals(tb)["r_diff"] - stage_residuals(base)["r_diff"]),
                                   np.nan_to_num(-s * col), rtol=1e-9, atol=1e-6)
        return tb
    small = diagnose(scaled(0.03), 2000.0)
    assert small.selected[0] == "imu_scale"
    assert small.magnitudes[0]["coefficients"]["TQ_model+m*D"] == pytest.approx(-0.03, rel=0.2)
    assert not small.magnitudes[0]["at_bound"]
    large = diagnose(scaled(0.3), 2000.0)
    assert large.selected[0] == "pressure_sensor_errors", large.selected
    only = diagnose(scaled(0.3), 2000.0, candidates=["imu_scale"])
    m = only.magnitudes[0]
    assert m["coefficients"]["TQ_model+m*D"] == pytest.approx(-IMU_SCALE_BOUND, rel=1e-6)
    assert m["at_bound"] == ["TQ_model+m*D"]
    assert any("at the physical bound" in msg for msg in only.messages)


def test_signature_bounds_are_physical_and_per_column():
    """The IMU scale errors are bounded as fractions (all columns), the seal friction's
    coefficients of the seal loads as friction coefficients, its constant level not."""
    from dynweisys.gap.signatures import IMU_SCALE_BOUND, SEAL_MU_BOUND

    sf = SIGNATURES["seal_friction"]
    b = sf.bounds(["boom:th*F_p*L", "boom:th*F_r*L", "boom:th*L"])
    assert b[0] == b[1] == SEAL_MU_BOUND and np.isinf(b[2])
    assert np.all(SIGNATURES["imu_scale"].bounds(["TQ_model+m*D", "w(s3)*d/ddphi_bm"]) == IMU_SCALE_BOUND)
    assert np.all(np.isinf(SIGNATURES["extra_boom_mass"].bounds(["f_J1,z"])))
    assert 0.06 < IMU_SCALE_BOUND <= 0.2 and 0.12 < SEAL_MU_BOUND <= 1.0
