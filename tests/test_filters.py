"""Tests of dynweisys.filters: streaming == batch, and both against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynweisys import filters as F


def _signal(seed=0, n=900, dt=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    m = 1024.0 + 40.0 * np.sin(2 * np.pi * 1.3 * t) + rng.normal(0, 15.0, n)
    m[rng.random(n) < 0.05] = np.nan
    valid = rng.random(n) > 0.05
    lifted = np.zeros(n, bool)
    lifted[50:400] = True
    lifted[500:880] = True
    return t, m, valid, lifted


# ------------------------------------------------------------------------ continuous median
def test_continuous_median_matches_numpy_over_slices():
    # independent reference: np.median over the valid samples from the phase start to i
    t, m, valid, lifted = _signal(1)
    got = F.continuous_median(t, m, valid, lifted)
    ok = valid & np.isfinite(m)
    ref = np.full(t.size, np.nan)
    for sl in F.lift_phases(lifted):
        for i in range(sl.start, sl.stop):
            sel = ok[sl.start : i + 1]
            vals = m[sl.start : i + 1][sel]
            ref[i] = np.median(vals) if vals.size else np.nan
    np.testing.assert_array_equal(got, ref)
    assert np.all(np.isnan(got[~lifted]))


def test_continuous_median_stream_equals_batch_and_resets_at_set_down():
    t, m, valid, lifted = _signal(2)
    f = F.ContinuousMedian()
    stream = np.array([f.update(*a) for a in zip(t, m, valid, lifted, strict=True)])
    np.testing.assert_array_equal(stream, F.continuous_median(t, m, valid, lifted))
    # the second phase does not remember the first: equal to a batch run on the phase alone
    sl = F.lift_phases(lifted)[1]
    np.testing.assert_array_equal(stream[sl], F.continuous_median(t[sl], m[sl], valid[sl]))


def test_continuous_median_converges_to_truth():
    # thesis 5.5: "the bigger the range, the more the continuous median converges"
    t, m, _, _ = _signal(3, n=3000)
    cm = F.continuous_median(t, m)
    assert abs(cm[-1] - 1024.0) < 3.0  # σ_median ≈ 1.25·σ/√n ≈ 1.3 kg for σ≈30 kg, n≈2850
    assert np.nanmax(np.abs(cm[2000:] - 1024.0)) < 5.0  # stays there once the window is large


# ---------------------------------------------------------------------------- running median
@pytest.mark.parametrize("window", [0.05, 0.3, 1.0])
def test_running_median_matches_numpy(window):
    t, m, valid, _ = _signal(4, n=400)
    got = F.running_median(t, m, window, valid)
    ok = valid & np.isfinite(m)
    ref = np.array([
        np.median(m[(t > ti - window) & (t <= ti) & ok]) if np.any((t > ti - window) & (t <= ti) & ok)
        else np.nan
        for ti in t
    ])
    np.testing.assert_array_equal(got, ref)
    f = F.RunningMedian(window)
    np.testing.assert_array_equal([f.update(*a) for a in zip(t, m, valid, strict=True)], got)


def test_running_median_rejects_bad_window():
    with pytest.raises(ValueError, match="window must be > 0"):
        F.RunningMedian(0.0)


# ---------------------------------------------------------------------------------- low-pass
def test_low_pass_step_response_is_exponential():
    # closed form: y(t) = 1 - exp(-t/τ) with τ = 1/(2π f_c), exact for a sampled step
    fc = 0.5
    t = np.arange(500) * 0.01
    x = np.ones_like(t)
    x[0] = 0.0
    y = F.low_pass(t, x, fc)
    tau = 1 / (2 * np.pi * fc)
    np.testing.assert_allclose(y[1:], 1 - np.exp(-t[1:] / tau), rtol=0, atol=1e-12)


def test_low_pass_gain_at_cutoff_is_minus_3db():
    fc = 1.0
    dt = 0.001
    t = np.arange(0, 20, dt)
    y = F.low_pass(t, np.sin(2 * np.pi * fc * t), fc)
    amp = np.max(np.abs(y[t > 10]))
    # exact ZOH discretisation of 1/(1+sτ) at dt=1 ms: gain within 0.5 % of 1/√2
    assert amp == pytest.approx(1 / np.sqrt(2), rel=5e-3)


def test_low_pass_holds_over_invalid_and_stream_equals_batch():
    t, m, valid, _ = _signal(5, n=300)
    y = F.low_pass(t, m, 2.0, valid)
    f = F.LowPass(2.0)
    np.testing.assert_array_equal([f.update(*a) for a in zip(t, m, valid, strict=True)], y)
    bad = ~(valid & np.isfinite(m))
    i = np.flatnonzero(bad[1:])[0] + 1
    assert y[i] == y[i - 1]


# --------------------------------------------------------------------------- segment medians
def test_segment_medians_split_3s_from_lift_off():
    t, m, valid, lifted = _signal(6, n=2000)
    lifted[:] = False
    lifted[100:1100] = True  # 10 s -> 3 whole segments, 1 s left over
    lifted[1300:1950] = True  # 6.5 s -> 2 segments
    segs = F.segment_medians(t, m, valid, lifted)
    assert [s.lift for s in segs] == [0, 0, 0, 1, 1]
    ok = valid & np.isfinite(m)
    for s in segs:
        sel = (t >= s.t_start - 1e-9) & (t < s.t_end - 1e-9) & lifted
        assert s.n_total == 300
        assert s.median == np.median(m[sel & ok])
    assert segs[0].t_start == pytest.approx(1.0) and segs[3].t_start == pytest.approx(13.0)
    part = F.segment_medians(t, m, valid, lifted, keep_partial=True)
    assert len(part) == 7 and part[3].n_total == 100 and part[6].n_total == 50


def test_segment_medians_stream_returns_median_on_completion():
    t = np.arange(700) * 0.01
    f = F.SegmentMedians(3.0)
    out = np.array([f.update(ti, 100.0 + ti) for ti in t])
    done = np.flatnonzero(np.isfinite(out))
    assert list(done) == [300, 600]
    assert out[300] == np.median(100 + t[:300])


# ------------------------------------------------------------------------- time to band
def test_time_to_band_on_decaying_oscillation():
    # m = ref + A e^(-t/T) cos(...) : the envelope leaves the band at t = T ln(A/band);
    # the last excursion outside the band is before that, the settling time is close to it.
    t = np.arange(0, 10, 0.01)
    A, T, band = 200.0, 0.8, 20.0
    m = 1024 + A * np.exp(-t / T) * np.cos(2 * np.pi * 2 * t)
    ts = F.time_to_band(t, m, 1024.0, band)
    assert ts <= T * math.log(A / band) + 0.01
    assert ts >= T * math.log(A / band) - 0.3  # within one half period of 2 Hz + sampling
    # all samples after it are in band, the one just before is not
    i = int(round(ts / 0.01))
    assert np.all(np.abs(m[i:] - 1024) <= band) and abs(m[i - 1] - 1024) > band


def test_time_to_band_never_settles_and_stream_candidate():
    t = np.arange(5) * 1.0
    assert math.isnan(F.time_to_band(t, [0, 100, 100, 100, 0], 100.0, 1.0))
    assert F.time_to_band(t, [100] * 5, 100.0, 1.0) == 0.0
    assert F.time_to_band(t + 10, [0, 100, 100, 100, 100], 100.0, 1.0, t0=9.0) == 2.0


def test_settling_times_per_phase_with_continuous_median_is_faster_than_raw():
    t, m, valid, lifted = _signal(7, n=3000)
    st_cm = F.settling_times(t, m, 1024.0, 20.0, lifted, valid)
    st_raw = F.settling_times(t, m, 1024.0, 20.0, lifted, valid, filt="raw")
    assert st_cm.shape == (2,)
    assert np.all(np.isfinite(st_cm))
    assert np.all(np.isnan(st_raw))  # raw noise σ≈30 kg never stays within ±20 kg
    with pytest.raises(ValueError, match="unknown filt"):
        F.settling_times(t, m, 1024.0, 20.0, lifted, filt="kalman")


# ------------------------------------------------------------------- property-based check
@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.floats(-1e4, 1e4), st.just(math.nan)), min_size=1, max_size=60),
       st.lists(st.booleans(), min_size=60, max_size=60))
def test_stream_equals_batch_property(values, lifted_bits):
    n = len(values)
    t = np.arange(n) * 0.01
    m = np.array(values)
    lifted = np.array(lifted_bits[:n])
    cm = F.ContinuousMedian()
    rm = F.RunningMedian(0.05)
    lp = F.LowPass(3.0)
    s_cm = [cm.update(ti, mi, True, li) for ti, mi, li in zip(t, m, lifted, strict=True)]
    s_rm = [rm.update(ti, mi) for ti, mi in zip(t, m, strict=True)]
    s_lp = [lp.update(ti, mi) for ti, mi in zip(t, m, strict=True)]
    np.testing.assert_array_equal(s_cm, F.continuous_median(t, m, lifted=lifted))
    np.testing.assert_array_equal(s_rm, F.running_median(t, m, 0.05))
    np.testing.assert_array_equal(s_lp, F.low_pass(t, m, 3.0))
    fin = m[np.isfinite(m)]
    if fin.size:  # a median never leaves the range of its inputs
        ok = np.isfinite(s_cm)
        assert np.all((np.array(s_cm)[ok] >= fin.min()) & (np.array(s_cm)[ok] <= fin.max()))


def test_settling_curve_rms_over_cycles():
    # two lifts with a decaying oscillation of different amplitude: the curve of each lift is
    # its continuous median − truth, the RMS is sqrt(mean of squares) across the lifts
    dt = 0.01
    k = np.arange(0, 4, dt)
    lift = lambda a: 1024 + a * np.exp(-k / 0.5) * np.cos(2 * np.pi * 2.5 * k)  # noqa: E731
    m = np.concatenate([np.zeros(100), lift(300.0), np.zeros(100), lift(150.0), np.zeros(50)])
    t = np.arange(m.size) * dt
    lifted = m > 0
    grid, dev, rms = F.settling_curve(t, m, 1024.0, lifted, t_max=3.0)
    assert dev.shape == (2, grid.size)
    sl = F.lift_phases(lifted)
    for j in range(2):
        cm = F.continuous_median(t[sl[j]], m[sl[j]]) - 1024.0
        np.testing.assert_allclose(dev[j], cm[: grid.size], atol=1e-12)
    np.testing.assert_allclose(rms, np.sqrt((dev[0] ** 2 + dev[1] ** 2) / 2))
    t_in = F.time_to_band(grid, rms, 0.0, 20.0)
    assert 0.0 < t_in < 3.0
    assert np.all(rms[grid >= t_in] <= 20.0)
