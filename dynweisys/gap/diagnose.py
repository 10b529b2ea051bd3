"""The gap diagnosis: where the residual sits, which effect explains it, how far a correction goes.

Input is a :class:`~dynweisys.gap.residuals.ResidualTable` (one or several recordings with a known
payload: a test weight, or the empty loader). The target is the instantaneous payload error
``e = r_diff / D`` [kg] (:func:`~dynweisys.gap.residuals.stage_residuals`).

Where
    :func:`where_table` (mean/RMS of the stage residuals per operating regime),
    :func:`residual_spectrum` (Welch) and :func:`cross_correlations` (residual vs inputs; a
    peak at a non-zero lag says time misalignment), :func:`torque_lag` (lag between the
    measured and modelled torque rates).
Which
    Every signature of :data:`~dynweisys.gap.signatures.SIGNATURES` is fitted by least squares
    in the payload domain (``e ≈ (X / D) @ beta``) and scored on held-out *time blocks*
    (:func:`block_folds`): contiguous blocks of ``block_s`` seconds, assigned to ``n_folds``
    folds at random (seeded); a fold's fit never sees a sample of its held-out blocks nor of a
    guard band of ``guard_s`` seconds around them (derivatives and filters reach across block
    edges). A greedy forward selection adds, at each step, the candidate with the largest
    held-out gain if it is significant — or, by the one-standard-error rule, a candidate with
    fewer columns whose block gains are not clearly below it (so that a superset signature
    does not win on noise). A backward pass then drops effects that the others make
    redundant and swaps in leaner equivalents (:func:`_swap_pass`). Indistinguishable candidates and unexplained residual
    are reported.
How far
    :class:`~dynweisys.gap.signatures.Correction` of the selected effects (fitted on all
    data), and a shrink table of held-out payload errors before and after, per effect alone
    and cumulatively.

Statistics
----------
Held-out gain of a model M over the current model C, per block b:
``g_b = Σ_{i∈b} (y_i − ŷ_C,i)² − (y_i − ŷ_M,i)²`` with out-of-fold predictions ŷ. The held-out
explained variance (EV) gain is ``Σ g_b / Σ y²`` (baseline: no correction, so a constant offset
counts as explainable). Blocks of ``block_s`` ≫ the residual's correlation time are close to
independent, so the effective sample size is the number B of blocks, not of samples. The
one-sided p-value is a sign-flip randomisation test of mean(g_b) > 0 over the B block gains
(a t-test was too conservative with gains that differ between recordings of different
payloads). A candidate is significant if p < ``alpha`` / (number of candidates) (Bonferroni)
and its EV gain ≥ ``min_gain``. The smallest p is 2^−B, so B should be ≳ 12 (a minute of
data at the default ``block_s`` = 5 s). On the plant's working cycles (the 18 single-effect
runs of the plant benchmark) the true effect alone reached significance in 5 runs with 5-s
blocks and in 3 with 10-s blocks; the three no-effect runs were clean with both.

Weighted least squares (``weight_recordings``): each recording weighs 1/σ² of its own
white-noise floor; the payload error's noise grows with the load.

Two candidates A, B cannot be told apart when B's columns reproduce A's fitted contribution:
``R²(Â | span X_B) ≥ indistinguishable_r2`` (default 0.9) on the table. The report also
gives the first canonical correlation between the candidates' column spaces (cosine of the
smallest principal angle; uncentred, in the payload domain).

The residual is *left unexplained* if nothing is significant while the residual is well above
its white-noise floor, or if the structured part of the remaining held-out variance
(remaining mean square minus the white-noise floor, estimated from first differences) exceeds
``unexplained_threshold`` of the initial mean square.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import signal

from .residuals import (
    GRAVITY,
    ResidualTable,
    lowpass,
    stage_residuals,
    time_derivative,
)
from .residuals import filled as _filled
from .residuals import sample_rate as _sample_rate
from .signatures import (
    SIGNATURES,
    Correction,
    CorrectionTerm,
    Signature,
    grid_columns,
    signature_columns,
)

__all__ = [
    "Fold",
    "block_folds",
    "cycle_ids",
    "where_table",
    "residual_spectrum",
    "cross_correlations",
    "torque_lag",
    "CandidateScore",
    "Diagnosis",
    "diagnose",
    "standstill_share",
    "reference_fit",
    "error_metrics",
]


# ------------------------------------------------------------------------------------------
# samples, blocks, cycles
# ------------------------------------------------------------------------------------------
def _usable(table: ResidualTable, e: np.ndarray, min_denominator: float) -> np.ndarray:
    return (table.valid & np.isfinite(e) & np.isfinite(table.denominator)
            & (np.abs(table.denominator) > min_denominator) & np.isfinite(table.payload_true))


def _unusable_recordings(table: ResidualTable, e: np.ndarray, usable: np.ndarray,
                         min_denominator: float, min_share: float) -> list[str]:
    """Messages for the recordings of which less than ``min_share`` of the samples with a
    known payload are ``usable``, with the share of each reason."""
    out = []
    known = np.isfinite(table.payload_true)
    big = np.isfinite(table.denominator) & (np.abs(table.denominator) > min_denominator)
    for r in np.unique(table.recording_id):
        sel = known & (table.recording_id == r)
        n = int(sel.sum())
        if n == 0 or usable[sel].mean() >= min_share:
            continue
        name = table.recording_names[int(r)] if int(r) < len(table.recording_names) else f"#{int(r)}"
        why = {"flagged by the weigher": ~table.valid[sel], "without a residual": ~np.isfinite(e[sel]),
               f"with |denominator| ≤ {min_denominator:g} N m/kg": ~big[sel]}
        out.append(f"Recording {name}: only {100 * usable[sel].mean():.0f} % of its {n} samples with a "
                   "known payload are usable ("
                   + ", ".join(f"{100 * f.mean():.0f} % {w}" for w, f in why.items() if f.any())
                   + "); the diagnosis sees little of it. Look at the weigher's flags on it.")
    return out


@dataclass(frozen=True)
class Fold:
    """One cross-validation fold (indices into the table).

    Attributes
    ----------
    train : ndarray of int
        Samples the fit may use.
    test : ndarray of int
        Held-out samples (whole blocks).
    test_blocks : ndarray of int
        Ids of the held-out blocks.
    """

    train: np.ndarray
    test: np.ndarray
    test_blocks: np.ndarray


def block_ids(table: ResidualTable, block_s: float = 10.0) -> np.ndarray:
    """Contiguous time-block id per sample (blocks never span two recordings)."""
    out = np.zeros(len(table), int)
    offset = 0
    for r in np.unique(table.recording_id):
        sel = np.flatnonzero(table.recording_id == r)
        t = table.time[sel]
        b = np.floor((t - np.nanmin(t)) / block_s).astype(int)
        out[sel] = b + offset
        offset += int(b.max()) + 1
    return out


def block_folds(table: ResidualTable, mask: np.ndarray | None = None, *, block_s: float = 10.0,
                n_folds: int = 5, guard_s: float = 1.0, seed: int = 0) -> list[Fold]:
    """Blocked cross-validation folds with guard bands.

    Parameters
    ----------
    table : ResidualTable
    mask : ndarray of bool (n,), optional
        Usable samples (default all).
    block_s : float
        Block length [s].
    n_folds : int
        Number of folds (blocks are shuffled with ``seed`` and dealt round-robin).
    guard_s : float
        Training samples closer than this to a held-out sample of the same recording are
        dropped from that fold's training set [s].
    seed : int

    Returns
    -------
    list of Fold
        Every usable sample is held out in exactly one fold.
    """
    n = len(table)
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    blocks = block_ids(table, block_s)
    used = np.unique(blocks[mask])
    rng = np.random.default_rng(seed)
    order = rng.permutation(used)
    n_folds = max(2, min(n_folds, used.size))
    fold_of = {int(b): i % n_folds for i, b in enumerate(order)}
    fold = np.array([fold_of.get(int(b), -1) for b in blocks])
    out = []
    for k in range(n_folds):
        test = mask & (fold == k)
        near = np.zeros(n, bool)
        if guard_s > 0:
            for r in np.unique(table.recording_id[test]):
                sel = np.flatnonzero(table.recording_id == r)
                tt = np.sort(table.time[sel][test[sel]])
                ts = table.time[sel]
                j = np.searchsorted(tt, ts)
                d_lo = np.abs(ts - tt[np.clip(j - 1, 0, tt.size - 1)])
                d_hi = np.abs(tt[np.clip(j, 0, tt.size - 1)] - ts)
                near[sel] = np.minimum(d_lo, d_hi) < guard_s
        train = mask & (fold != k) & ~near
        out.append(Fold(np.flatnonzero(train), np.flatnonzero(test),
                        np.unique(blocks[test])))
    return out


def cycle_ids(table: ResidualTable, mask: np.ndarray, cycle_s: float = 20.0) -> np.ndarray:
    """Working-cycle id per sample (−1 where not usable).

    A cycle is a contiguous run of usable samples of one recording with one known payload,
    cut into pieces of at most ``cycle_s`` seconds. Used for the per-cycle median error
    (the thesis' accuracy measure, 5.6).
    """
    n = len(table)
    out = np.full(n, -1)
    cid = 0
    i = 0
    m = np.asarray(mask, bool)
    while i < n:
        if not m[i]:
            i += 1
            continue
        j = i
        t0 = table.time[i]
        while (j + 1 < n and m[j + 1] and table.recording_id[j + 1] == table.recording_id[i]
               and table.payload_true[j + 1] == table.payload_true[i]
               and table.time[j + 1] - t0 < cycle_s):
            j += 1
        out[i:j + 1] = cid
        cid += 1
        i = j + 1
    return out


def error_metrics(err: np.ndarray, cycles: np.ndarray, capacity: float) -> dict[str, float]:
    """RMS, mean and worst per-cycle median of a payload error [kg] and in % of capacity."""
    ok = np.isfinite(err) & (cycles >= 0)
    e = err[ok]
    c = cycles[ok]
    rms = float(np.sqrt(np.mean(e ** 2))) if e.size else np.nan
    med = [abs(float(np.median(e[c == k]))) for k in np.unique(c)]
    worst = max(med) if med else np.nan
    return {"rms_kg": rms, "mean_kg": float(np.mean(e)) if e.size else np.nan,
            "worst_cycle_median_kg": worst, "rms_pct": 100 * rms / capacity,
            "worst_cycle_median_pct": 100 * worst / capacity}


# ------------------------------------------------------------------------------------------
# where
# ------------------------------------------------------------------------------------------
#: Regime thresholds: stroke velocity [m/s], angular acceleration [rad/s²], tilt [rad].
REGIME_THRESHOLDS = {"v_still": 0.003, "v_fast": 0.05, "acc_low": 0.2, "acc_high": 1.0,
                     "tilt_small": np.radians(2.0), "tilt_large": np.radians(5.0)}


def _moving(table: ResidualTable) -> np.ndarray:
    """True where some cylinder moves at least ``REGIME_THRESHOLDS['v_still']`` (the regimes'
    ``state``: motion, else standstill)."""
    moving = np.zeros(len(table), bool)
    for fn in table.functions:
        moving |= np.abs(table.stroke_velocity[fn]) >= REGIME_THRESHOLDS["v_still"]
    return moving


def regimes(table: ResidualTable) -> dict[str, np.ndarray]:
    """Operating-regime labels per sample (factor → array of str labels)."""
    th = REGIME_THRESHOLDS
    out: dict[str, np.ndarray] = {}
    for fn in table.functions:
        v = table.stroke_velocity[fn]
        mv = np.abs(v) >= th["v_still"]
        out[f"{fn} direction"] = np.where(~mv, "still", np.where(v > 0, "extend", "retract"))
        out[f"{fn} speed"] = np.where(~mv, "still", np.where(np.abs(v) < th["v_fast"], "slow",
                                                             "fast"))
    a = np.abs(table.ddphi_bm)
    out["boom acceleration"] = np.where(a < th["acc_low"], "low",
                                        np.where(a < th["acc_high"], "medium", "high"))
    for name, ang in (("boom angle", table.phi_bm), ("tool angle", table.phi_4)):
        deg = np.degrees(ang)
        edges = np.arange(np.floor(np.nanmin(deg) / 15) * 15, np.nanmax(deg) + 15, 15)
        k = np.clip(np.digitize(deg, edges) - 1, 0, max(len(edges) - 2, 0))
        out[name] = np.array([f"{edges[i]:+.0f}..{edges[i] + 15:+.0f} deg" for i in k])
    out["payload"] = np.array([f"{m:.0f} kg" if np.isfinite(m) else "unknown"
                               for m in table.payload_true])
    ti = np.abs(table.tilt)
    out["tilt"] = np.where(ti < th["tilt_small"], "<2 deg",
                           np.where(ti < th["tilt_large"], "2-5 deg", ">5 deg"))
    out["state"] = np.where(_moving(table), "motion", "standstill")
    return out


_LEVEL_ORDER = {"retract": 0, "still": 1, "extend": 2, "slow": 2, "fast": 3, "low": 0,
                "medium": 1, "high": 2, "<2 deg": 0, "2-5 deg": 1, ">5 deg": 2, "standstill": 0,
                "motion": 1}


def _level_key(label: str):
    if label in _LEVEL_ORDER:
        return (0, _LEVEL_ORDER[label], label)
    try:
        return (1, float(label.split("..")[0].split(" ")[0]), label)
    except ValueError:
        return (2, 0.0, label)


def where_table(table: ResidualTable, mask: np.ndarray | None = None,
                e: np.ndarray | None = None) -> list[dict]:
    """Mean and RMS of the stage residuals per regime.

    Parameters
    ----------
    table : ResidualTable
    mask : ndarray of bool, optional
        Samples to use (default: valid and finite).
    e : ndarray, optional
        Payload error to tabulate instead of the stage residual ``e`` [kg].

    Returns
    -------
    list of dict
        Rows with ``factor``, ``level``, ``n``, ``mean_kg``, ``rms_kg`` (payload error e),
        ``mean_r_diff``, ``rms_r_diff`` [N m], ``mean_r_j1``, ``mean_r_j2`` [N m] (NaN where not
        available).
    """
    st = stage_residuals(table)
    e = st["e"] if e is None else e
    mask = (table.valid & np.isfinite(e)) if mask is None else mask
    rows = []
    for factor, lab in regimes(table).items():
        for level in sorted(set(lab[mask]), key=_level_key):
            s = mask & (lab == level)
            if not s.any():
                continue

            def mean(x, s=s):
                x = x[s]
                x = x[np.isfinite(x)]
                return float(np.mean(x)) if x.size else np.nan
            rows.append({"factor": factor, "level": str(level), "n": int(s.sum()),
                         "mean_kg": mean(e), "rms_kg": float(np.sqrt(np.mean(e[s] ** 2))),
                         "mean_r_diff": mean(st["r_diff"]),
                         "rms_r_diff": float(np.sqrt(np.nanmean(st["r_diff"][s] ** 2))),
                         "mean_r_j1": mean(st["r_j1"]), "mean_r_j2": mean(st["r_j2"])})
    return rows


def residual_spectrum(table: ResidualTable, e: np.ndarray, mask: np.ndarray,
                      nperseg: int = 1024) -> dict:
    """Welch power spectral density of the payload error, averaged over recordings.

    Returns
    -------
    dict
        ``f`` [Hz], ``psd`` [kg²/Hz], ``peak_hz`` (largest peak above 0.1 Hz),
        ``pendulum_band`` (f range [Hz] of rope pendulums 0.2–5 m), ``pendulum_band_power``
        (fraction of the power in that band), ``pendulum_length_m`` and
        ``pendulum_excess``: the rope length l whose narrow band (±10 % around √(g/l)/2π)
        stands out most against its flanks, and by which PSD ratio (≈ 1 for a smooth
        spectrum; a swinging payload gives ≫ 1), ``fs`` [Hz].
    """
    fs = _sample_rate(table)
    acc, weight, f = None, 0.0, None
    for r in np.unique(table.recording_id):
        sel = table.recording_id == r
        x = _filled(e[sel], mask[sel])
        if x.size < 16:
            continue
        fr, p = signal.welch(x - np.mean(x), fs=fs, nperseg=min(nperseg, x.size))
        if f is None:
            f = fr
        elif fr.shape != f.shape:
            p = np.interp(f, fr, p)
        acc = p * x.size if acc is None else acc + p * x.size
        weight += x.size
    if acc is None:
        return {"f": np.zeros(0), "psd": np.zeros(0), "peak_hz": np.nan,
                "pendulum_band": (np.nan, np.nan), "pendulum_band_power": np.nan,
                "pendulum_length_m": np.nan, "pendulum_excess": np.nan, "fs": fs}
    psd = acc / weight
    band = (np.sqrt(GRAVITY / 5.0) / (2 * np.pi), np.sqrt(GRAVITY / 0.2) / (2 * np.pi))
    df = f[1] - f[0] if f.size > 1 else 1.0
    total = float(np.sum(psd) * df)
    inb = (f >= band[0]) & (f <= band[1])
    hi = f > 0.1
    peak = float(f[hi][np.argmax(psd[hi])]) if hi.any() else np.nan
    # narrow-band scan over rope lengths: PSD within ±10 % of √(g/l)/2π against its flanks
    best = (np.nan, 0.0)
    for length in np.geomspace(0.2, 5.0, 30):
        fl = np.sqrt(GRAVITY / length) / (2 * np.pi)
        core = (f >= 0.9 * fl) & (f <= 1.1 * fl)
        flank = ((f >= 0.6 * fl) & (f < 0.85 * fl)) | ((f > 1.15 * fl) & (f <= 1.5 * fl))
        if core.any() and flank.any():
            ratio = float(np.mean(psd[core]) / max(np.mean(psd[flank]), 1e-300))
            if ratio > best[1]:
                best = (float(length), ratio)
    return {"f": f, "psd": psd, "peak_hz": peak, "pendulum_band": band,
            "pendulum_band_power": float(np.sum(psd[inb]) * df / total) if total > 0 else 0.0,
            "pendulum_length_m": best[0], "pendulum_excess": best[1], "fs": fs}


def _xcorr(a: np.ndarray, b: np.ndarray, ok: np.ndarray, rid: np.ndarray, max_lag: int):
    """Pearson correlation of a(t) with b(t − lag) pooled over recordings, lags −L..L."""
    lags = np.arange(-max_lag, max_lag + 1)
    num = np.zeros(lags.size)
    na = np.zeros(lags.size)
    nb = np.zeros(lags.size)
    for r in np.unique(rid):
        sel = np.flatnonzero(rid == r)
        x, y, o = a[sel], b[sel], ok[sel]
        x = np.where(o, x - np.mean(x[o]) if o.any() else 0, 0.0)
        y = np.where(o, y - np.mean(y[o]) if o.any() else 0, 0.0)
        m = x.size
        for i, lag in enumerate(lags):
            if abs(lag) >= m:
                continue
            if lag >= 0:
                xs, ys = x[lag:], y[:m - lag]
            else:
                xs, ys = x[:m + lag], y[-lag:]
            num[i] += np.dot(xs, ys)
            na[i] += np.dot(xs, xs)
            nb[i] += np.dot(ys, ys)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = num / np.sqrt(na * nb)
    return lags, np.nan_to_num(rho)


def _inputs(table: ResidualTable) -> dict[str, np.ndarray]:
    out = {f"v_{fn}": table.stroke_velocity[fn] for fn in table.functions}
    out["ddphi_bm"] = table.ddphi_bm
    out["ddphi_4"] = table.ddphi_4
    for k in sorted(table.pressure):
        out[f"d/dt {k}"] = time_derivative(table, np.nan_to_num(table.pressure[k]))
    return out


def cross_correlations(table: ResidualTable, e: np.ndarray, mask: np.ndarray,
                       max_lag_s: float = 1.0, min_rho: float = 0.2) -> list[dict]:
    """Cross-correlation of the payload error with the inputs.

    For each input x (stroke velocities, angular accelerations, pressure rates) the Pearson
    correlation of e(t) with x(t − lag) for |lag| ≤ ``max_lag_s``. A peak at a non-zero lag
    that is clearly stronger than at lag 0 (``|ρ_peak| ≥ min_rho`` and ≥ 1.5·|ρ_0|, lag ≥ 2
    samples and inside 80 % of the window: slow inputs correlate at any lag) is flagged
    ``misaligned``: the residual follows that input late (lag > 0) or early. A heuristic for
    the "where" page; the time-lag candidate and :func:`torque_lag` quantify it.

    Returns
    -------
    list of dict
        ``input``, ``lags_s`` [s], ``rho``, ``best_lag_s`` [s], ``rho_best``, ``rho_0``,
        ``misaligned``.
    """
    fs = _sample_rate(table)
    L = max(1, int(round(max_lag_s * fs)))
    rows = []
    for name, x in _inputs(table).items():
        ok = mask & np.isfinite(x)
        lags, rho = _xcorr(e, np.nan_to_num(x), ok, table.recording_id, L)
        i = int(np.argmax(np.abs(rho)))
        r0 = float(rho[L])
        rows.append({"input": name, "lags_s": lags / fs, "rho": rho,
                     "best_lag_s": float(lags[i] / fs), "rho_best": float(rho[i]), "rho_0": r0,
                     "misaligned": bool(2 <= abs(lags[i]) < 0.8 * L and abs(rho[i]) >= min_rho
                                        and abs(rho[i]) >= 1.5 * abs(r0))})
    return rows


def torque_lag(table: ResidualTable, mask: np.ndarray, max_lag_s: float = 0.2,
               cutoff_hz: float = 3.0) -> float:
    """Lag of the measured against the modelled torque rate [s] (> 0: measured is late).

    Cross-correlates d/dt(TQ1_meas − TQ2_meas) with d/dt(TQ1_model − TQ2_model + m·D), both
    low-passed at ``cutoff_hz`` without phase shift (the derivative of sensor noise would
    swamp the peak), and refines the peak by a parabola through its neighbours.
    """
    fs = _sample_rate(table)
    L = max(2, int(round(max_lag_s * fs)))
    a = time_derivative(table, lowpass(table, table.tq1_meas - table.tq2_meas, cutoff_hz))
    b = time_derivative(table, lowpass(table, table.tq1_model - table.tq2_model
                                        + table.load * table.denominator, cutoff_hz))
    lags, rho = _xcorr(a, b, mask, table.recording_id, L)
    i = int(np.argmax(rho))
    if 0 < i < rho.size - 1:
        y0, y1, y2 = rho[i - 1], rho[i], rho[i + 1]
        d = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / d if d != 0 else 0.0
    else:
        off = 0.0
    return float((lags[i] + off) / fs)


# ------------------------------------------------------------------------------------------
# which
# ------------------------------------------------------------------------------------------
@dataclass
class _Design:
    name: str
    params: dict
    X: np.ndarray          # (n_usable, k) payload domain [kg per coefficient unit]
    names: list
    bound: np.ndarray | None = None   # (k,) |coefficient| bound (Signature.coef_bound), or none


def _joint_design(items: Sequence) -> tuple[np.ndarray, np.ndarray | None]:
    """The joint design of arrays (unbounded coefficients) and :class:`_Design` (their
    ``bound``): the columns side by side and the per-column bounds (None when there is none)."""
    Xs = [it.X if isinstance(it, _Design) else it for it in items]
    Z = np.hstack(Xs) if len(Xs) > 1 else Xs[0]
    bs = [it.bound if isinstance(it, _Design) else None for it in items]
    if all(b is None for b in bs):
        return Z, None
    return Z, np.concatenate([np.full(X.shape[1], np.inf) if b is None else b
                              for X, b in zip(Xs, bs, strict=True)])


def _lowpass_masked(table: ResidualTable, A: np.ndarray, mask: np.ndarray, cutoff_hz: float
                    ) -> np.ndarray:
    """Zero-phase low-pass of each column within each recording, after filling the samples
    outside ``mask`` by linear interpolation (linear in A: a linear model y = Xβ carries over
    to the filtered y and X with the same β)."""
    A2 = np.asarray(A, float).reshape(len(table), -1)
    fs = _sample_rate(table)
    if cutoff_hz >= 0.5 * fs:
        return A2.reshape(A.shape)
    sos = signal.butter(2, cutoff_hz, fs=fs, output="sos")
    out = np.zeros_like(A2)
    for r in np.unique(table.recording_id):
        sel = np.flatnonzero(table.recording_id == r)
        m = mask[sel]
        for j in range(A2.shape[1]):
            x = _filled(np.where(m, A2[sel, j], 0.0), m & np.isfinite(A2[sel, j]))
            out[sel, j] = signal.sosfiltfilt(sos, x) if x.size > 15 else x
    return out.reshape(A.shape)


def _payload_columns(table: ResidualTable, X: np.ndarray, rows: np.ndarray,
                     lowpass: tuple | None = None) -> np.ndarray:
    """Signature columns [N m] in the payload domain at the usable samples ``rows``: divided by
    the denominator D, and with ``lowpass`` = (mask, cutoff) low-passed first (the samples
    outside the mask filled, :func:`_lowpass_masked`)."""
    if lowpass is None:
        return X[rows] / table.denominator[rows][:, None]
    mask, cutoff = lowpass
    with np.errstate(divide="ignore", invalid="ignore"):
        XD = X / table.denominator[:, None]
    return _lowpass_masked(table, XD, mask, cutoff)[rows]


def _designs(table: ResidualTable, rows: np.ndarray, candidates: Mapping[str, Signature],
             lowpass: tuple | None = None) -> dict[str, list[_Design]]:
    out: dict[str, list[_Design]] = {}
    for name, sig in candidates.items():
        lst = []
        for params, X, names in grid_columns(sig, table):
            X = _payload_columns(table, X, rows, lowpass)
            keep = np.sqrt(np.mean(X ** 2, axis=0)) > 0 if X.size else np.zeros(0, bool)
            if not keep.any():
                continue
            kept = [n for n, k in zip(names, keep, strict=True) if k]
            bound = sig.bounds(kept)
            lst.append(_Design(name, dict(params), X[:, keep], kept,
                               bound if np.isfinite(bound).any() else None))
        if lst:
            out[name] = lst
    return out


def _bounded_quadratic(G: np.ndarray, g: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """argmin bᵀGb − 2gᵀb subject to |b_j| ≤ bound_j (G symmetric positive semi-definite; bound
    may hold inf): the bounded-variable least squares ‖Ub − c‖² with G = UᵀU and Uᵀc = g (the
    Cholesky factor; a square root from the eigenvalues where G is numerically singular)."""
    from scipy.linalg import LinAlgError, cholesky, solve_triangular
    from scipy.optimize import lsq_linear

    try:
        U = cholesky(G, lower=False)
        c = solve_triangular(U, g, trans="T")
    except LinAlgError:
        w, V = np.linalg.eigh(G)
        keep = w > w.max() * 1e-12
        U = np.sqrt(w[keep])[:, None] * V[:, keep].T
        c = (V[:, keep].T @ g) / np.sqrt(w[keep])
    return lsq_linear(U, c, bounds=(-bound, bound), method="bvls").x


def _lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares by scaled normal equations (pseudo-inverse for rank deficiency)."""
    if X.shape[1] == 0:
        return np.zeros(0)
    s = np.sqrt(np.mean(X ** 2, axis=0))
    s[s == 0] = 1.0
    Z = X / s
    G = Z.T @ Z
    b, *_ = np.linalg.lstsq(G, Z.T @ y, rcond=1e-12)
    return b / s


RIDGE = 1e-6
"""Ridge of the least-squares fits on unit-energy columns (project choice: shrinks the directions
the data hold with less than about 1e-6 of a column's energy, leaves the others alone)."""
TRANSFER_UNSEEN = 1e-3
"""Ridge weight (relative to a column's mean square over all payload levels) toward the pooled
fit in :func:`_transfer_sse` (project choice, made before the benchmark replays)."""


class _CrossValidator:
    """Least-squares fits per fold from Gram matrices summed over sample *atoms*.

    An atom is the set of usable samples with the same held-out fold and the same training
    membership in every fold (guard bands make the latter differ from "not held out"). A fold's
    training Gram matrix is the sum over the atoms that are in its training set, so one pass
    over the data serves all folds; no held-out or guard sample enters a fold's fit.
    """

    def __init__(self, y: np.ndarray, folds, fit_log=None):
        self.y = y
        n, K = y.size, len(folds)
        self.K = K
        self.test = [np.asarray(te) for _, te in folds]
        member = np.zeros((n, K), bool)
        test_fold = np.full(n, -1)
        for k, (tr, te) in enumerate(folds):
            member[tr, k] = True
            test_fold[te] = k
        key = test_fold + 1 + (K + 1) * (member @ (1 << np.arange(K)))
        uk, inv = np.unique(key, return_inverse=True)
        self.atoms = [np.flatnonzero(inv == i) for i in range(uk.size)]
        self.atom_in_train = np.array([member[a[0]] for a in self.atoms]).reshape(-1, K)
        self.yy = np.array([float(np.dot(y[a], y[a])) for a in self.atoms])
        self.fit_log = fit_log

    def _used(self, w: np.ndarray) -> np.ndarray:
        """The samples whose Gram matrices a fit actually summed (for the fit log)."""
        return np.sort(np.concatenate([self.atoms[i] for i in np.flatnonzero(w)]))

    def _stats(self, Z):
        G = np.array([Z[a].T @ Z[a] for a in self.atoms])
        g = np.array([Z[a].T @ self.y[a] for a in self.atoms])
        return G, g

    @staticmethod
    def _solve(G, g, bound=None):
        """Least squares from a Gram matrix, the columns scaled to unit energy and a ridge of
        :data:`RIDGE` on that scale: two columns that are nearly one in a fold's training
        samples get opposite coefficients of thousands that cancel there and not on the
        held-out block (a withheld seal-friction change on the diagnosis protocol, seed 3: the
        bucket's piston- and rod-seal columns, smallest eigenvalue 3e-11 of the fold's
        unit-energy Gram matrix, gave a held-out gain of −342 instead of +0.55)."""
        d = np.sqrt(np.clip(np.diag(G), 0, None))
        d[d == 0] = 1.0
        Gs = G / np.outer(d, d)
        Gs[np.diag_indices_from(Gs)] += RIDGE
        b, *_ = np.linalg.lstsq(Gs, g / d, rcond=1e-12)
        if bound is not None and np.any(np.abs(b) > bound * d):
            b = _bounded_quadratic(Gs, g / d, bound * d)
        return b / d

    def predict(self, Xs: Sequence[np.ndarray]):
        """Out-of-fold predictions and the summed training SSE of the joint design (arrays, or
        :class:`_Design` whose coefficients are bounded)."""
        Z, bound = _joint_design(Xs)
        G, g = self._stats(Z)
        pred = np.zeros(self.y.size)
        sse = 0.0
        for k in range(self.K):
            w = self.atom_in_train[:, k]
            Gk, gk = G[w].sum(axis=0), g[w].sum(axis=0)
            b = self._solve(Gk, gk, bound)
            if self.fit_log is not None:
                self.fit_log.append(self._used(w))
            pred[self.test[k]] = Z[self.test[k]] @ b
            sse += float(self.yy[w].sum() - 2 * b @ gk + b @ Gk @ b)
        return pred, sse

    def fit_all(self, Xs: Sequence[np.ndarray]):
        """Coefficients and SSE of the joint design on all usable samples."""
        Z, bound = _joint_design(Xs)
        G, g = self._stats(Z)
        Ga, ga = G.sum(axis=0), g.sum(axis=0)
        b = self._solve(Ga, ga, bound)
        return b, float(self.yy.sum() - 2 * b @ ga + b @ Ga @ b)

    def cv_candidate(self, fixed: Sequence[np.ndarray], cand: Sequence[_Design]):
        """Out-of-fold predictions of fixed + candidate, the grid value chosen per fold on the
        training data (training SSE)."""
        if len(cand) == 1:
            return self.predict(list(fixed) + [cand[0]])[0]
        best_pred = np.zeros(self.y.size)
        best_sse = np.full(self.K, np.inf)
        for d in cand:
            Z, bound = _joint_design(list(fixed) + [d])
            G, g = self._stats(Z)
            for k in range(self.K):
                w = self.atom_in_train[:, k]
                Gk, gk = G[w].sum(axis=0), g[w].sum(axis=0)
                b = self._solve(Gk, gk, bound)
                if self.fit_log is not None:
                    self.fit_log.append(self._used(w))
                sse = float(self.yy[w].sum() - 2 * b @ gk + b @ Gk @ b)
                if sse < best_sse[k]:
                    best_sse[k] = sse
                    best_pred[self.test[k]] = Z[self.test[k]] @ b
        return best_pred

    def best_design(self, fixed: Sequence[np.ndarray], cand: Sequence[_Design]) -> _Design:
        """The grid value with the smallest SSE on all usable samples."""
        if len(cand) == 1:
            return cand[0]
        return min(cand, key=lambda d: self.fit_all(list(fixed) + [d])[1])


@dataclass
class CandidateScore:
    """Held-out score of one candidate at one step of the selection.

    Attributes
    ----------
    effect : str
    params : dict
        Grid parameters chosen on all data (for the report).
    gain : float
        Held-out explained-variance gain over the current model (fraction of Σe²).
    p_value : float
        One-sided block t-test p-value of the gain.
    significant : bool
    n_columns : int
    transfers : bool
        With two or more known payloads, from the second step on: the current model with this
        candidate added predicts each lighter payload level from a fit on the heavier ones no
        worse than without it (within the tolerance of :func:`_parsimonious`;
        :func:`_transfer_sse`). An effect is a physical constant, the same with and without a
        test weight; a candidate that only fits by trading columns against the ones already
        chosen does not transfer.
        With ``diagnose(transfer_gate=True)`` only candidates that transfer are selected. True
        when not tested.
    """

    effect: str
    params: dict
    gain: float
    p_value: float
    significant: bool
    n_columns: int
    transfers: bool = True


def _block_gain(y, pred_old, pred_new, blocks):
    r_old = (y - pred_old) ** 2
    r_new = (y - pred_new) ** 2
    ub, inv = np.unique(blocks, return_inverse=True)
    g = np.bincount(inv, weights=r_old - r_new, minlength=ub.size)
    return g


def _p_value(g: np.ndarray, n_draws: int = 20000, seed: int = 12345) -> float:
    """One-sided sign-flip randomisation p-value of mean(g) > 0 (block gains g).

    Under the null the candidate carries no information about held-out blocks, so each
    block's gain is as likely negative as positive (out-of-sample it is even biased
    negative: the test is conservative). The smallest attainable p is 1/(n_draws + 1), and
    not below 2**-B for B blocks.
    """
    g = np.asarray(g, float)
    if g.size < 3:
        return 1.0
    obs = float(np.mean(g))
    if obs <= 0:
        return 1.0
    rng = np.random.default_rng(seed)
    signs = rng.choice(np.array([-1.0, 1.0]), size=(n_draws, g.size))
    null = signs @ g / g.size
    return float((1 + np.count_nonzero(null >= obs - 1e-12 * abs(obs))) / (n_draws + 1))


def _near_miss(scores, block_gains: Mapping[str, np.ndarray], threshold: float, min_gain: float):
    """The best single candidate that is not significant but explains ≥ ``min_gain`` of the
    held-out residual: (score, blocks carrying 90 % of its positive gain, blocks with any), or
    None.

    The sign-flip test cannot fall below 2^-B with B blocks whose gain is not zero; a gain
    concentrated in a few blocks stays insignificant however large it is.
    """
    best = max((sc for sc in scores if not sc.significant and sc.gain >= min_gain
                and sc.p_value >= threshold), key=lambda sc: sc.gain, default=None)
    if best is None or best.effect not in block_gains:
        return None
    g = np.asarray(block_gains[best.effect], float)
    pos = np.sort(g[g > 0])[::-1]
    if pos.size == 0:
        return None
    n_inf = int(np.searchsorted(np.cumsum(pos), 0.9 * pos.sum()) + 1)
    return best, n_inf, int(np.count_nonzero(g))


def _r2_in_span(c: np.ndarray, X: np.ndarray) -> float:
    ss = float(np.dot(c, c))
    if ss == 0 or X.shape[1] == 0:
        return 0.0
    b = _lstsq(X, c)
    r = c - X @ b
    return 1.0 - float(np.dot(r, r)) / ss


def canonical_correlation(XA: np.ndarray, XB: np.ndarray) -> float:
    """First canonical correlation (uncentred) between two column spaces, in [0, 1].

    Computed from the Gram matrices: the largest singular value of
    G_AA^{-1/2} G_AB G_BB^{-1/2} (pseudo-inverse square roots for rank-deficient sets).
    """
    if XA.shape[1] == 0 or XB.shape[1] == 0:
        return 0.0

    def isqrt(X):
        Z = X / (np.sqrt(np.mean(X ** 2, axis=0)) + 1e-300)
        w, V = np.linalg.eigh(Z.T @ Z)
        keep = w > w.max() * 1e-10
        return Z, V[:, keep] / np.sqrt(w[keep])
    ZA, WA = isqrt(XA)
    ZB, WB = isqrt(XB)
    M = WA.T @ (ZA.T @ ZB) @ WB
    return float(min(1.0, np.linalg.svd(M, compute_uv=False)[0]))


def _swap_pass(cv: _CrossValidator, y, blocks, selected: list, designs,
               transfer: Callable[[list], float] | None = None,
               transfer_tolerance: float = 0.05) -> list:
    """Backward elimination, then swaps: drop a selected effect, or replace it by a candidate
    with fewer columns, when the joint model's held-out block errors are not clearly worse
    (one-standard-error rule).

    Greedy selection with an effect still missing can prefer a superset signature that soaks
    up part of the missing effect; with all effects in, the leaner one is as good.

    With ``transfer`` (a set of designs → :func:`_transfer_sse`; two or more known payloads) a
    drop or swap must also predict each lighter payload level from the heavier ones within
    ``transfer_tolerance`` of the set it replaces, the test the greedy step applied
    (:func:`_parsimonious`), and of several admissible drops the one leaving the set that
    transfers best is made. Without it the elimination undid that test: on a withheld extra
    boom mass the greedy step chose the payload-independent oil mass over the IMU scale error
    (transfer error 5.0e6 against 4.4e7), added the scale error second for a 2.6 % gain, and the
    elimination then dropped the oil mass, because the scale error's model-torque column alone
    fitted the time blocks as well.
    """
    selected = list(selected)
    if transfer is None:        # no payload levels to compare: every trial transfers
        def transfer(ds):
            return 0.0

    def transfers(t_trial, t_base):
        return t_trial <= (1.0 + transfer_tolerance) * t_base

    def block_sse(ds):
        p = cv.predict(list(ds))[0] if ds else np.zeros(y.size)
        ub, inv = np.unique(blocks, return_inverse=True)
        return np.bincount(inv, weights=(y - p) ** 2, minlength=ub.size)

    def not_worse(diff):
        se = float(np.std(diff, ddof=1) / np.sqrt(diff.size)) if diff.size > 1 else 0.0
        return float(np.mean(diff)) <= se

    # backward elimination: drop an effect the others make redundant
    while len(selected) > 1:
        base = block_sse(selected)
        t_base = transfer(selected)
        drops = []
        for i in range(len(selected)):
            trial = selected[:i] + selected[i + 1:]
            diff = block_sse(trial) - base
            t_trial = transfer(trial)
            if not_worse(diff) and transfers(t_trial, t_base):
                drops.append((t_trial, float(diff.mean()), i))
        if not drops:
            break
        selected.pop(min(drops)[2])
    for i in range(len(selected)):
        base = block_sse(selected)
        t_base = transfer(selected)
        others = selected[:i] + selected[i + 1:]
        best = None
        for name, cand in designs.items():
            if any(d.name == name for d in selected):
                continue
            d_new = cv.best_design(others, cand)
            if d_new.X.shape[1] >= selected[i].X.shape[1]:
                continue
            trial = selected[:i] + [d_new] + selected[i + 1:]
            diff = block_sse(trial) - base
            if not_worse(diff) and transfers(transfer(trial), t_base) and (best is None or diff.sum() < best[1]):
                best = (d_new, float(diff.sum()))
        if best is not None:
            selected[i] = best[0]
    return selected


def _transfer_sse(y: np.ndarray, X: np.ndarray, groups: np.ndarray,
                  unseen: float = TRANSFER_UNSEEN) -> float:
    """Squared error of predicting each lighter payload level from a fit on the heavier ones:
    an effect's parameters are physical constants, the same with and without a test weight.

    Only downward: a fit on the loaded recordings sees every column, the payload's own terms
    (m·D, m·∂D/∂θ) at their largest, and the lighter levels then test the part that does not
    scale with the payload. The other way round a fit on the empty loader cannot see a column
    that vanishes there (m·D: coefficient 0) and extrapolates the payload-scaled ones from
    where they are smallest, multiplying their noise by the payload ratio, so every
    payload-scaled signature mispredicted the loaded recordings whatever the effect. On the
    plant's diagnosis protocol (seed 11, 23 saved runs) the two-way test named the withheld
    IMU scale error, IMU bias and pressure-sensor error as something else (extra boom mass,
    hose forces); downward only, all three for themselves (first choice right in 8 of the 9
    runs whose effect added ≥ 10 kg, against 5).

    The fit on the heavier levels is a ridge toward the fit on all levels, each coefficient
    weighted by ``unseen`` × its column's mean square over all levels: where the heavier levels
    determine a combination of columns poorly (nearly collinear there, or vanishing) it stays
    at the pooled value instead of extrapolating their noise onto the lighter level. Without
    it the IMU scale error's 10 columns (gyro-rate and angle sensitivities) mispredicted the
    empty loader, and its run was named as a pressure-sensor error again.
    """
    s = np.sqrt(np.mean(X ** 2, axis=0))
    s[s == 0] = 1.0
    Z = X / s                      # unit mean square over all levels: the ridge is unseen·I
    b_all = _lstsq(X, y) * s       # the pooled fit, on that scale
    ridge = unseen * np.eye(Z.shape[1])
    sse = 0.0
    for g in np.unique(groups)[:-1]:
        test, train = groups == g, groups > g
        Zt, k = Z[train], int(np.count_nonzero(train))
        b = np.linalg.lstsq(Zt.T @ Zt + k * ridge, Zt.T @ y[train] + k * unseen * b_all,
                            rcond=1e-12)[0]
        sse += float(np.sum((y[test] - Z[test] @ b) ** 2))
    return sse


def _parsimonious(scores: Sequence[CandidateScore], gains: Mapping[str, np.ndarray],
                  transfer: Callable[[str], float] | Mapping[str, float] | None = None,
                  near_gain: float = 0.10, transfer_tolerance: float = 0.05) -> str:
    """One-standard-error rule: the significant candidate with the fewest columns among
    those whose block gains are not clearly below the best significant one's (mean difference < its standard
    error over blocks); ties by gain.

    With ``transfer`` (candidate → :func:`_transfer_sse`, a mapping or a function evaluated only
    for the candidates near the best; two or more known payloads), the
    significant candidates whose gain is within ``near_gain`` (relative) of the best are told
    apart by it first: only those that predict each lighter payload level from a fit on the
    heavier ones within ``transfer_tolerance`` of the best do, and the rule above picks among
    them. On the plant's diagnosis protocol an extra boom mass (payload-independent) and an IMU scale error
    (∝ the model torque, payload included) explained the table to 0.413 and 0.423; fitted on the
    empty loader only the mass predicted the loaded one (transfer error 2.85e6 against 3.53e6;
    that was the two-way test of before December 21, see :func:`_transfer_sse`).
    """
    best = next(c for c in scores if c.significant)
    gb = gains[best.effect]
    if transfer:
        near = [c for c in scores if c.significant and c.gain >= (1.0 - near_gain) * best.gain]
        if len(near) > 1:
            sse = {c.effect: transfer(c.effect) if callable(transfer) else transfer[c.effect] for c in near}
            t_best = min(sse.values())
            keep = [c for c in near if sse[c.effect] <= (1.0 + transfer_tolerance) * t_best]
            best = max(keep, key=lambda c: c.gain)
            gb = gains[best.effect]
            scores = keep
    pool = []
    for c in scores:
        if not c.significant:
            continue
        diff = gb - gains[c.effect]
        se = float(np.std(diff, ddof=1) / np.sqrt(diff.size)) if diff.size > 1 else 0.0
        if float(np.mean(diff)) <= se:
            pool.append(c)
    return min(pool, key=lambda c: (c.n_columns, -c.gain)).effect


@dataclass
class Diagnosis:
    """Result of :func:`diagnose` (data only; :func:`~dynweisys.gap.report.write_report` draws it).

    Attributes
    ----------
    capacity : float
        Machine capacity [kg] for the % figures.
    stages : dict
        RMS of the stage residuals (``r_j1``, ``r_j2``, ``r_diff`` [N m], ``e``,
        ``payload_error`` [kg]).
    where : list of dict
        :func:`where_table` rows.
    spectrum : dict
        :func:`residual_spectrum`.
    xcorr : list of dict
        :func:`cross_correlations`.
    torque_lag_s : float
        :func:`torque_lag` [s].
    ranking : list of CandidateScore
        All candidates alone against no correction, best first.
    steps : list of list of CandidateScore
        The scores at each step of the greedy selection.
    selected : list of str
        Effects selected, in order.
    correction : Correction
        Fitted on all usable data (jointly for the selected effects).
    change_correction : Correction or None
        With ``diagnose(reference=...)``: :attr:`correction` less the reference's coefficients
        (:func:`reference_fit`; a column the reference cannot determine keeps its coefficient),
        the correction of what changed since the reference state; None without a reference.
    magnitudes : list of dict
        Per selected effect: ``effect``, ``params``, ``coefficients`` (dict column → value),
        ``rms_kg`` and ``max_kg`` of its contribution to the payload error, ``at_bound`` the
        columns whose coefficient sits at its physical bound (:attr:`Signature.coef_bound`);
        with ``diagnose(reference=...)`` also ``reference_coefficients`` and ``change``
        (:func:`reference_fit`).
    indistinguishable : dict
        Selected effect → list of (candidate, R²) whose columns reproduce its contribution.
    collinear_groups : list of list of str
        Each selected effect with the candidates it cannot be told apart from.
    cca : ndarray (k, k) and cca_names : list of str
        First canonical correlation between candidate column spaces.
    unexplained_fraction : float
        Held-out remaining Σe² / initial Σe² after the selected corrections.
    structured_unexplained_fraction : float
        Same with the white-noise floor removed.
    noise_floor_kg : float
        Estimated white-noise RMS of e [kg].
    left_unexplained : bool
    messages : list of str
        Plain-language findings.
    shrink : list of dict
        Held-out payload errors before/after per effect alone and cumulatively.
    standstill : dict
        :func:`standstill_share` of the remaining held-out residual (after the selected
        corrections): ``share_samples``, ``share_residual``, ``concentration``.
    series : dict
        ``time``, ``recording_id``, ``e``, ``e_fit`` (the error as fitted: low-passed if
        ``lowpass_hz``), ``e_corrected`` (``e_fit`` minus the held-out prediction of the
        selected corrections), ``usable`` for the plots; with a reference also
        ``e_corrected_change`` (the held-out prediction less the reference's part, as
        :attr:`change_correction` corrects).
    settings : dict
    """

    capacity: float
    stages: dict
    where: list
    spectrum: dict
    xcorr: list
    torque_lag_s: float
    ranking: list
    steps: list
    selected: list
    correction: Correction
    magnitudes: list
    indistinguishable: dict
    collinear_groups: list
    cca: np.ndarray
    cca_names: list
    unexplained_fraction: float
    structured_unexplained_fraction: float
    noise_floor_kg: float
    left_unexplained: bool
    messages: list
    shrink: list
    series: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    standstill: dict = field(default_factory=dict)
    change_correction: Correction | None = None

    @property
    def top(self) -> list[str]:
        """Candidates by single-candidate held-out gain, best first."""
        return [c.effect for c in self.ranking]


def _white_noise_var(e: np.ndarray, ok: np.ndarray, rid: np.ndarray) -> float:
    """Variance of the white part of e from first differences of adjacent usable samples."""
    d = np.diff(e)
    good = ok[1:] & ok[:-1] & (rid[1:] == rid[:-1])
    return float(np.mean(d[good] ** 2) / 2) if good.any() else 0.0


def _recording_weights(table: ResidualTable, e: np.ndarray, usable: np.ndarray,
                       rows: np.ndarray) -> np.ndarray:
    """√weights of the usable samples ``rows``: 1/σ of each recording's white-noise floor
    (:func:`_white_noise_var`), scaled to a mean square of 1 (``diagnose(weight_recordings=True)``)."""
    sw = np.ones(rows.size)
    rid_rows = table.recording_id[rows]
    for r in np.unique(rid_rows):
        sel = table.recording_id == r
        v = _white_noise_var(e[sel], usable[sel], table.recording_id[sel])
        if v > 0:
            sw[rid_rows == r] = 1.0 / np.sqrt(v)
    return sw / np.sqrt(np.mean(sw ** 2)) if sw.size else sw


def reference_fit(reference: ResidualTable | Iterable[ResidualTable], effects: Sequence[tuple],
                  candidates: Mapping[str, Signature] | None = None, *, min_denominator: float = 1.0,
                  lowpass_hz: float | None = None, weight_recordings: bool = True) -> list[dict]:
    """The selected effects' columns fitted jointly on reference recordings: what a diagnosis'
    coefficients are when none of those effects has changed.

    The residual of a real chain (and of the plant against its estimator) carries a background
    that no candidate describes, and least squares lays its projection onto the columns of
    whatever effect is fitted. Recordings of the same machine in a reference state (after
    commissioning, the benchmark's no-effect runs) carry the same background: the
    coefficients fitted on them are that projection, and the run's coefficients minus them
    are the effect's change. On the plant's diagnosis protocol (the slow test
    ``test_plant_imu_misalignment_named_first_and_sized``: mounting errors of 0.0610 rad on
    φ_BM and −0.0206 rad on the gravity direction) the fitted angles came out as 0.0751 and
    −0.0333. The loaded recordings of three no-effect runs (seeds 501, 502 and 7, each fitted
    alone) put +0.0094 to +0.0114 and −0.0117 to −0.0130 rad on the same columns: the
    seal-friction indeterminacy at low speed (``standstill_share``), which no candidate
    describes. Fitted on the two baseline runs as the diagnosis weighs them (both payloads)
    the reference is +0.0073 and −0.0070, and the change 0.0679 and −0.0264 rad.

    Parameters
    ----------
    reference : ResidualTable or iterable of ResidualTable
        Recordings with known payload, prepared like the diagnosed ones (the same corrections
        applied).
    effects : sequence of (name, params, column names)
        The fitted designs: signature name, its grid parameters and the columns fitted.
    candidates : mapping name → Signature, optional
        Default :data:`~dynweisys.gap.signatures.SIGNATURES`.
    min_denominator, lowpass_hz, weight_recordings
        As in :func:`diagnose`.

    Returns
    -------
    list of dict
        Per effect: column name → coefficient (NaN for a column that is zero throughout the
        usable reference samples, e.g. a range-floor column where no sensor reached it).

    Raises
    ------
    ValueError
        No usable reference sample.
    """
    cands = SIGNATURES if candidates is None else candidates
    ref = ResidualTable.concat([reference] if isinstance(reference, ResidualTable) else list(reference))
    e = stage_residuals(ref)["e"]
    usable = _usable(ref, e, min_denominator)
    rows = np.flatnonzero(usable)
    if rows.size == 0:
        raise ValueError("no usable sample in the reference recordings (known payload, valid, "
                         f"|D| ≥ {min_denominator:g})")
    y = e[rows] if lowpass_hz is None else _lowpass_masked(ref, e, usable, lowpass_hz)[rows]
    sw = _recording_weights(ref, e, usable, rows) if weight_recordings else np.ones(rows.size)
    Xs, sizes = [], []
    for name, params, cols in effects:
        X, names = signature_columns(cands[name], ref, params)
        X = np.column_stack([X[:, names.index(c)] if c in names else np.zeros(len(ref)) for c in cols])
        XD = _payload_columns(ref, X, rows, None if lowpass_hz is None else (usable, lowpass_hz))
        Xs.append(np.nan_to_num(XD) * sw[:, None])
        sizes.append(len(cols))
    Z = np.hstack(Xs)
    bound = np.concatenate([cands[name].bounds(list(cols)) for name, _, cols in effects])
    G = Z.T @ Z
    b = _CrossValidator._solve(G, Z.T @ (y * sw), bound if np.isfinite(bound).any() else None)
    b[np.diag(G) <= 0] = np.nan
    out, k = [], 0
    for (_, _, cols), m in zip(effects, sizes, strict=True):
        out.append(dict(zip(cols, b[k:k + m].tolist(), strict=True)))
        k += m
    return out


def standstill_share(table: ResidualTable, rows: np.ndarray, r: np.ndarray) -> dict:
    """How much of a residual sits where every cylinder stands (:func:`regimes`' ``state``
    standstill).

    Returns ``share_samples`` (of ``rows``), ``share_residual`` (of Σr² over ``rows``) and
    their ratio ``concentration`` (1 = spread like the samples; NaN if undefined). At
    standstill the seal friction is stiction or pre-sliding: its level depends on how the
    cylinder came to rest and how the load changed since (thesis 4.1.2.1 and A.6), the steady
    friction model (eq. 4.11) does not describe it and neither pressures nor IMUs observe it.
    On the plant's diagnosis protocol (the two seed-11 no-effect runs, empty and 1024 kg, after
    the baseline correction, low-passed at 2 Hz) 11 % of the samples carried 27 % and 31 % of
    the residual's mean square, and on the loaded recording the difference between the
    estimator's and the plant's own friction explained R² 0.885 of the error.
    """
    still = ~_moving(table)[rows]
    tot = float(np.sum(r ** 2))
    n = int(rows.size)
    if n == 0 or tot <= 0:
        return {"share_samples": float(still.mean()) if n else np.nan, "share_residual": np.nan,
                "concentration": np.nan}
    a, b = float(still.mean()), float(np.sum(r[still] ** 2)) / tot
    return {"share_samples": a, "share_residual": b, "concentration": b / a if a > 0 else np.nan}


def diagnose(tables: ResidualTable | Iterable[ResidualTable], capacity: float = 2000.0, *,
             candidates: Mapping[str, Signature] | Iterable[str] | None = None,
             block_s: float = 5.0, n_folds: int = 5, guard_s: float = 1.0, alpha: float = 0.01,
             min_gain: float = 0.01, max_effects: int = 3, indistinguishable_r2: float = 0.9,
             unexplained_threshold: float = 0.25, min_denominator: float = 1.0,
             outlier_mad: float | None = None, lowpass_hz: float | None = None,
             cycle_s: float = 20.0, seed: int = 0, fit_log: list | None = None,
             payload_transfer: bool = True, transfer_tolerance: float = 0.05,
             transfer_gate: bool = True, weight_recordings: bool = True,
             near_miss_gain: float = 0.2, min_usable_share: float = 0.5,
             standstill_factor: float = 2.0, standstill_share_min: float = 0.25,
             reference: ResidualTable | Iterable[ResidualTable] | None = None) -> Diagnosis:
    """Diagnose the sim-to-real gap: where, which effect, how far a correction closes it.

    Parameters
    ----------
    tables : ResidualTable or iterable of ResidualTable
        Recordings with known payload (test weight or 0 for empty); concatenated.
    capacity : float
        Machine capacity for the % figures [kg].
    candidates : mapping name → Signature, or names, optional
        Default: all of :data:`~dynweisys.gap.signatures.SIGNATURES`.
    block_s, n_folds, guard_s, seed
        Block cross-validation (:func:`block_folds`) [s, -, s, -].
    alpha : float
        Family-wise significance level (Bonferroni over the candidates).
    min_gain : float
        Smallest held-out EV gain worth selecting (fraction).
    max_effects : int
        Most effects the greedy selection adds.
    indistinguishable_r2 : float
        R² above which a candidate reproduces a selected effect's contribution.
    unexplained_threshold : float
        Structured remaining fraction above which the residual is left unexplained.
    min_denominator : float
        Samples with |D| below this are not used [N m/kg].
    outlier_mad : float or None
        Samples whose error deviates from the median by more than this many robust standard
        deviations (1.4826 · MAD) are left out of fits and scores (dynamic spikes, e.g. at end
        stops, would otherwise swamp slow effects); None (default) keeps all. Off by default
        because it also removes the signal of spiky effects (an inertia error shows exactly at
        the acceleration peaks). The where-tables and the spectrum use all usable samples.
    lowpass_hz : float or None
        If given, the payload error and every signature column are low-passed (zero phase,
        per recording) before fitting and scoring, so that slow effects (masses, scale,
        friction levels) are judged on what a cycle median sees rather than on dynamic
        spikes [Hz]. Linear, so the coefficients keep their meaning; the shrink table then
        refers to the low-passed error.
    cycle_s : float
        Longest working cycle for the per-cycle median [s].
    weight_recordings : bool
        Weighted least squares: each recording's samples weigh 1/σ² of its own white-noise floor
        (first differences of its payload error, :func:`_white_noise_var`; the fits, gains and
        tests then run on the whitened error, the shrink table stays in kilograms). The payload
        error's noise grows with the load (IMU noise in D and N: ≈ 10 kg empty against ≈ 40 kg
        with 1024 kg on the plant's working cycles), so an unweighted fit lets the loaded
        recordings' noise drown effects that the empty ones show clearly. The weight is one
        number per recording from its sample-to-sample differences (white noise, not the slow
        shapes the candidates fit); no fit sees a held-out sample's value.
    payload_transfer : bool
        Tell candidates that fit about equally well apart by whether a fit on the heavier known
        payloads predicts the lighter ones (:func:`_transfer_sse`, :func:`_parsimonious`), keep
        the elimination and swaps after the greedy steps to the same test (:func:`_swap_pass`),
        and say for each later step's candidate whether adding it keeps that prediction
        (:attr:`CandidateScore.transfers`); only with two or more payload levels.
    transfer_tolerance : float
        Relative slack of those payload-transfer comparisons.
    near_miss_gain : float
        When nothing is significant, the best single candidate is still named in the messages
        if it explains at least this fraction of the held-out residual (a large effect seen in
        a few time blocks only, e.g. a swinging load in two lifts, has a held-out gain but
        too few blocks for the sign-flip test; :func:`_near_miss`).
    min_usable_share : float
        A recording of which less than this share of the samples with a known payload is
        usable (weigher flags, no residual, a denominator below ``min_denominator``) is named
        in the messages with the reasons: the diagnosis would otherwise just not see it (on
        the plant a swinging load that dropped onto the ground at start-up once left the
        position detection on a wrong branch for a whole recording).
    standstill_factor, standstill_share_min : float
        The messages say that the remaining residual sits at standstill
        (:func:`standstill_share`, :attr:`Diagnosis.standstill`) when that is at least
        ``standstill_share_min`` of its mean square and ``standstill_factor`` times the
        standstill samples' share.
    transfer_gate : bool
        Select only candidates that transfer (default). On the plant's diagnosis protocol an
        extra boom mass was named first either way; without the gate the IMU scale error came
        second and took two thirds of the mass' moment (fitted 66 kg·m for 212, with the gate
        216). A fit that is to absorb shared structure rather than name it (the benchmark's
        baseline, :func:`~dynweisys.gap.harness.run_benchmark`) goes without it.
    reference : ResidualTable or iterable of ResidualTable, optional
        Recordings of the same machine in a reference state (prepared alike): the selected
        effects' columns are also fitted on them (:func:`reference_fit`), and each entry of
        :attr:`Diagnosis.magnitudes` gets ``reference_coefficients`` and ``change`` (the
        coefficients minus the reference's: the effect's change since then, with the
        projection of a background both share taken off). They are not used for the
        selection, the correction or the scores.
    fit_log : list, optional
        If given, every training index set used by a held-out fit is appended (indices into
        the usable samples' order; see ``settings['usable_index']``): the tests prove the
        held-out blocks stay out of every fit.

    Returns
    -------
    Diagnosis

    Examples
    --------
    >>> from dynweisys.gap.harness import synthetic_table, inject
    >>> base = synthetic_table(seed=1, n_recordings=2, duration=60.0)
    >>> tb = inject(base, "extra_boom_mass", [1.0, -0.4], magnitude_kg=15.0, seed=2)
    >>> d = diagnose(tb, 2000.0)
    >>> d.selected[0]
    'extra_boom_mass'
    """
    table = ResidualTable.concat([tables] if isinstance(tables, ResidualTable) else list(tables))
    if candidates is None:
        cands = dict(SIGNATURES)
    elif isinstance(candidates, Mapping):
        cands = dict(candidates)
    else:
        cands = {k: SIGNATURES[k] for k in candidates}
    st = stage_residuals(table)
    e_all = st["e"]
    usable = _usable(table, e_all, min_denominator)
    outliers = np.zeros(len(table), bool)
    if outlier_mad is not None and usable.any():
        med = float(np.median(e_all[usable]))
        mad = 1.4826 * float(np.median(np.abs(e_all[usable] - med)))
        if mad > 0:
            outliers = usable & (np.abs(e_all - med) > outlier_mad * mad)
    where_mask = usable.copy()
    usable = usable & ~outliers
    rows = np.flatnonzero(usable)
    y = e_all[rows]
    if lowpass_hz is not None:
        y = _lowpass_masked(table, e_all, usable, lowpass_hz)[rows]
    sw = _recording_weights(table, e_all, usable, rows) if weight_recordings else np.ones(y.size)
    y_kg = y
    y = y * sw
    ss0 = float(np.sum(y ** 2))
    folds_full = block_folds(table, usable, block_s=block_s, n_folds=n_folds, guard_s=guard_s,
                             seed=seed)
    pos = np.full(len(table), -1)
    pos[rows] = np.arange(rows.size)
    folds = [(pos[f.train], pos[f.test]) for f in folds_full]
    blocks = block_ids(table, block_s)[rows]
    designs = _designs(table, rows, cands,
                       None if lowpass_hz is None else (usable, lowpass_hz))
    for lst in designs.values():
        for d in lst:
            d.X = d.X * sw[:, None]
    cycles = cycle_ids(table, usable, cycle_s)[rows]
    levels = np.round(np.asarray(table.payload_true, float)[rows], 0)  # the known test weights

    # -- single-candidate ranking and greedy selection ------------------------------------
    selected: list[_Design] = []
    pred_sel = np.zeros(y.size)
    steps: list[list[CandidateScore]] = []
    single_pred: dict[str, np.ndarray] = {}
    single_blocks: dict[str, np.ndarray] = {}    # step 0: each candidate's held-out block gains
    cumulative: list[tuple[str, np.ndarray]] = []
    n_cand = max(1, len(designs))
    cv = _CrossValidator(y, folds, fit_log)
    set_transfer = None     # a set of designs -> its payload-transfer error (two or more payloads)
    if payload_transfer and np.unique(levels).size > 1:
        def set_transfer(ds):
            return _transfer_sse(y, np.column_stack([d.X for d in ds]), levels)
    for step in range(max(1, max_effects)):
        fixed = list(selected)
        scores, preds = [], {}
        for name, cand in designs.items():
            if any(d.name == name for d in selected):
                continue
            p = cv.cv_candidate(fixed, cand)
            g = _block_gain(y, pred_sel, p, blocks)
            gain = float(np.sum(g)) / ss0 if ss0 > 0 else 0.0
            pv = _p_value(g)
            best = cv.best_design(fixed, cand)
            scores.append(CandidateScore(name, best.params, gain, pv,
                                         bool(pv < alpha / n_cand and gain >= min_gain),
                                         best.X.shape[1]))
            preds[name] = (p, best, g)
            if step == 0:
                single_pred[name] = p
                single_blocks[name] = g
        scores.sort(key=lambda s: -s.gain)
        transfer = None
        if set_transfer is not None:
            t_cache: dict[str, float] = {}

            def transfer(name, preds=preds, t_cache=t_cache):
                if name not in t_cache:
                    t_cache[name] = set_transfer(selected + [preds[name][1]])
                return t_cache[name]
            if selected:
                t_fixed = set_transfer(selected)
                scores = [replace(c, transfers=bool(transfer(c.effect) <= (1.0 + transfer_tolerance) * t_fixed))
                          if c.significant else c for c in scores]
        steps.append(scores)
        eligible = [c for c in scores if c.significant and (c.transfers or not transfer_gate)]
        if not eligible or len(selected) >= max_effects:
            break
        top = _parsimonious(eligible, {k: v[2] for k, v in preds.items()}, transfer,
                            transfer_tolerance=transfer_tolerance)
        pred_sel, best, _ = preds[top]
        selected.append(best)
        cumulative.append((top, pred_sel.copy()))
    ranking = steps[0] if steps else []
    if len(selected) > 1:
        selected = _swap_pass(cv, y, blocks, selected, designs, set_transfer, transfer_tolerance)
        cumulative = []
        for i in range(len(selected)):
            p, _ = cv.predict(selected[:i + 1])
            cumulative.append((selected[i].name, p))
        pred_sel = cumulative[-1][1]

    # -- final joint fit -------------------------------------------------------------------
    beta = cv.fit_all(selected)[0] if selected else np.zeros(0)
    terms, magnitudes, k0 = [], [], 0
    full_cols = {}
    for d in selected:
        X_full, names_full = signature_columns(cands[d.name], table, d.params)
        full_cols[d.name] = names_full
        b_sel = beta[k0:k0 + d.X.shape[1]]
        k0 += d.X.shape[1]
        coef = np.zeros(len(names_full))
        for nm, b in zip(d.names, b_sel, strict=True):
            coef[names_full.index(nm)] = b
        terms.append(CorrectionTerm(d.name, d.params, coef, tuple(names_full)))
        contrib = d.X @ b_sel / sw
        at_bound = ([nm for nm, b, lim in zip(d.names, b_sel, d.bound, strict=True)
                     if np.isfinite(lim) and abs(b) >= lim * (1 - 1e-6)] if d.bound is not None else [])
        magnitudes.append({"effect": d.name, "params": d.params,
                           "coefficients": dict(zip(names_full, coef.tolist(), strict=True)),
                           "rms_kg": float(np.sqrt(np.mean(contrib ** 2))),
                           "max_kg": float(np.max(np.abs(contrib))), "at_bound": at_bound})
    correction = Correction(tuple(terms))
    if reference is not None:
        refs = reference_fit(reference, [(d.name, d.params, d.names) for d in selected], cands,
                             min_denominator=min_denominator, lowpass_hz=lowpass_hz,
                             weight_recordings=weight_recordings) if selected else []
        for m, r in zip(magnitudes, refs, strict=True):
            m["reference_coefficients"] = {k: r.get(k, np.nan) for k in m["coefficients"]}
            m["change"] = {k: v - m["reference_coefficients"][k] for k, v in m["coefficients"].items()}
        change_correction = Correction(tuple(
            replace(t, coefficients=np.array([c - r if np.isfinite(r) else c for c, r in zip(
                t.coefficients, m["reference_coefficients"].values(), strict=True)]))
            for t, m in zip(terms, magnitudes, strict=True)))
        # the reference's part of the selected columns, on the usable samples [kg]
        ref_part = np.zeros(y.size)
        for d, r in zip(selected, refs, strict=True):
            ref_part += (d.X / sw[:, None]) @ np.nan_to_num(np.array([r[nm] for nm in d.names]))
    else:
        change_correction, ref_part = None, None

    # -- indistinguishable candidates ------------------------------------------------------
    indist: dict[str, list] = {}
    k0 = 0
    for d in selected:
        contrib = d.X @ beta[k0:k0 + d.X.shape[1]]
        k0 += d.X.shape[1]
        lst = []
        for name, cand in designs.items():
            if name == d.name:
                continue
            r2 = max(_r2_in_span(contrib, c.X) for c in cand)
            if r2 >= indistinguishable_r2:
                lst.append((name, r2))
        indist[d.name] = sorted(lst, key=lambda t: -t[1])
    groups = [[k] + [n for n, _ in v] for k, v in indist.items() if v]
    names = list(designs)
    reps = {nm: cv.best_design([], designs[nm]).X for nm in names}
    cca = np.eye(len(names))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            cca[i, j] = cca[j, i] = canonical_correlation(reps[names[i]], reps[names[j]])

    # -- unexplained -----------------------------------------------------------------------
    ok_all = np.zeros(len(table), bool)
    ok_all[rows] = True
    noise_var = _white_noise_var(e_all, ok_all, table.recording_id)
    if lowpass_hz is not None:   # the part of white noise that passes the filter
        noise_var *= min(1.0, 2.0 * lowpass_hz / _sample_rate(table))
    pred_kg = pred_sel / sw
    remaining = float(np.mean((y_kg - pred_kg) ** 2)) if y.size else 0.0
    ms0 = float(np.mean(y_kg ** 2)) if y.size else 0.0
    unexpl = remaining / ms0 if ms0 > 0 else 0.0
    struct = max(0.0, remaining - noise_var) / ms0 if ms0 > 0 else 0.0
    messages = _unusable_recordings(table, e_all, where_mask, min_denominator, min_usable_share)
    n_blocks = int(np.unique(blocks).size)
    if 2.0 ** -n_blocks >= alpha / n_cand:
        messages.append(f"Only {n_blocks} time blocks: no candidate can reach significance "
                        f"(p ≥ 2^-{n_blocks} > α/k = {alpha / n_cand:.2g}); record more or "
                        "shorten block_s.")
    if not selected:
        messages.append("No candidate explains a significant part of the held-out residual.")
        near = _near_miss(steps[0] if steps else [], single_blocks, alpha / n_cand, near_miss_gain)
        if near is not None:
            sc, n_inf, n_all = near
            hint = getattr(cands.get(sc.effect), "separated_by", "")
            few = 2.0 ** -n_inf >= alpha / n_cand
            messages.append(
                f"{sc.effect} comes closest: it explains {100 * sc.gain:.0f} % of the held-out "
                f"residual, but {n_inf} of the {n_all} time blocks it touches carry 90 % of that "
                f"gain (p = {sc.p_value:.2g}, α/k = {alpha / n_cand:.2g}"
                + ("; with so few blocks no test of them can reach it)" if few else ")")
                + ". Record more of what shows it to confirm or rule it out"
                + (f" ({hint})." if hint else "."))
    for m in magnitudes:
        if m["at_bound"]:
            messages.append(
                f"{m['effect']}: {', '.join(m['at_bound'])} at the physical bound of the fit "
                "(Signature.coef_bound): the effect would have to be larger than it can be to "
                "explain this residual, so part of it is likely another effect.")
    left = struct > unexplained_threshold
    if left:
        messages.append(f"{100 * struct:.0f} % of the residual's mean square is structured "
                        "(above the white-noise floor) and unexplained by the candidates.")
    for k, v in indist.items():
        if v:
            hints = [f"{n}: {cands[n].separated_by}" for n in [k] + [n for n, _ in v]
                     if getattr(cands.get(n), "separated_by", "")]
            messages.append(f"{k} cannot be told apart from " + ", ".join(
                f"{n} (R²={r:.2f})" for n, r in v) + " on these data."
                + (" Recordings that would tell them apart: " + "; ".join(hints) + "." if hints else ""))
    still = standstill_share(table, rows, y_kg - pred_kg)
    if still["share_residual"] >= standstill_share_min and still["concentration"] >= standstill_factor:
        messages.append(
            f"{100 * still['share_residual']:.0f} % of the remaining residual's mean square sits at "
            f"standstill ({100 * still['share_samples']:.0f} % of the samples, "
            f"{still['concentration']:.1f}× their share). There the seal friction is stiction or "
            "pre-sliding, which the friction model (eq. 4.11) leaves out (thesis 4.1.2.1, A.6) and "
            "these sensors cannot observe: judge the weighing on the move, or take the standstill "
            "samples as the floor of what any correction can reach.")
    xc = cross_correlations(table, e_all, ok_all)
    spec = residual_spectrum(table, e_all, where_mask)
    if outliers.any():
        messages.append(f"{100 * outliers.sum() / max(where_mask.sum(), 1):.1f} % of the samples "
                        f"deviate by more than {outlier_mad:g} robust standard deviations (MAD) "
                        "and are left out of the fits and scores (they are in the 'where' "
                        "tables and the spectrum).")
    if spec["pendulum_excess"] > 4.0:
        messages.append(f"Narrow-band peak at the pendulum frequency of a {spec['pendulum_length_m']:.2f} m "
                        f"rope ({spec['pendulum_excess']:.0f}× its flanks): swinging payload?")
    for r in sorted([r for r in xc if r["misaligned"]], key=lambda r: -abs(r["rho_best"]))[:2]:
        if r["misaligned"]:
            messages.append(f"Residual correlates best with {r['input']} at a lag of "
                            f"{1000 * r['best_lag_s']:.0f} ms (ρ={r['rho_best']:.2f} vs "
                            f"{r['rho_0']:.2f} at 0): time misalignment?")

    # -- shrink ----------------------------------------------------------------------------
    before = error_metrics(y_kg, cycles, capacity)
    shrink = [{"step": "before", "effect": "-", "mode": "none", **before,
               "closed_kg": 0.0, "closed_pct": 0.0}]

    def row(label, mode, pred):
        m = error_metrics(y_kg - pred / sw, cycles, capacity)
        return {"step": label, "effect": label, "mode": mode, **m,
                "closed_kg": before["rms_kg"] - m["rms_kg"],
                "closed_pct": 100 * (1 - m["rms_kg"] / before["rms_kg"])
                if before["rms_kg"] > 0 else 0.0}
    for name, _ in cumulative:
        shrink.append(row(name, "alone", single_pred[name]))
    for i, (name, p) in enumerate(cumulative):
        shrink.append(row(" + ".join(n for n, _ in cumulative[:i + 1]), "cumulative", p))
        shrink[-1]["effect"] = name

    e_corr = np.full(len(table), np.nan)
    e_corr[rows] = y_kg - pred_kg
    extra = {}
    if ref_part is not None:     # the held-out prediction less the reference's part
        extra["e_corrected_change"] = np.full(len(table), np.nan)
        extra["e_corrected_change"][rows] = y_kg - pred_kg + ref_part
    e_fit = np.full(len(table), np.nan)
    e_fit[rows] = y_kg
    stages = {k: float(np.sqrt(np.nanmean(v[usable] ** 2))) if np.isfinite(v[usable]).any()
              else np.nan for k, v in st.items() if k in ("r_j1", "r_j2", "r_diff", "e",
                                                           "payload_error")}
    return Diagnosis(
        capacity=capacity, stages=stages, where=where_table(table, where_mask),
        spectrum=spec, xcorr=xc,
        torque_lag_s=torque_lag(table, usable), ranking=ranking, steps=steps,
        selected=[d.name for d in selected], correction=correction, magnitudes=magnitudes,
        indistinguishable=indist, collinear_groups=groups, cca=cca, cca_names=names,
        unexplained_fraction=unexpl, structured_unexplained_fraction=struct,
        noise_floor_kg=float(np.sqrt(noise_var)), left_unexplained=bool(left),
        messages=messages, shrink=shrink, standstill=still, change_correction=change_correction,
        series={"time": table.time, "recording_id": table.recording_id, "e": e_all,
                "e_fit": e_fit, "e_corrected": e_corr, **extra, "usable": where_mask,
                "recording_names": table.recording_names},
        settings={"block_s": block_s, "n_folds": n_folds, "guard_s": guard_s, "alpha": alpha,
                  "min_gain": min_gain, "max_effects": max_effects, "seed": seed,
                  "indistinguishable_r2": indistinguishable_r2, "n_samples": int(rows.size),
                  "n_blocks": int(np.unique(blocks).size), "usable_index": rows,
                  "outlier_mad": outlier_mad, "n_outliers": int(outliers.sum()),
                  "lowpass_hz": lowpass_hz, "payload_transfer": payload_transfer,
                  "transfer_tolerance": transfer_tolerance, "transfer_gate": transfer_gate,
                  "weight_recordings": weight_recordings,
                  "reference": reference is not None,
                  "folds": folds},
    )
