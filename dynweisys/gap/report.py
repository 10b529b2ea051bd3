"""Report of a gap diagnosis: one Markdown page and five figures a person reads in a minute.

:func:`write_report` draws a :class:`~dynweisys.gap.diagnose.Diagnosis`:

- ``residual_time.png``: payload error vs time per recording, before and after the correction
  (held-out predictions);
- ``regimes.png``: mean and RMS of the payload error per operating regime;
- ``spectrum.png``: Welch spectrum with the rope-pendulum band shaded;
- ``xcorr.png``: cross-correlation with the inputs, the best lag marked;
- ``ranking.png``: held-out explained-variance gain per candidate, and the shrink of the error.

:func:`diagnose_main` is the body of ``dynweisys diagnose``: it turns recordings into residual
tables with a callable the caller provides (the Weigher), diagnoses and writes the report.
Units at this edge: kg, % of capacity, ms, Hz.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from .diagnose import REGIME_THRESHOLDS, Diagnosis, diagnose
from .residuals import ResidualTable
from .signatures import SIGNATURES

__all__ = ["write_report", "diagnosis_summary", "diagnose_main", "FIGURES"]

#: File names of the figures.
FIGURES = ("residual_time.png", "regimes.png", "spectrum.png", "xcorr.png", "ranking.png")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Lay out, write (PNG, 90 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _plt().close(fig)


def _fig_time(d: Diagnosis, path: Path, max_recordings: int = 6) -> None:
    plt = _plt()
    s = d.series
    rids = np.unique(s["recording_id"])[:max_recordings]
    fig, axes = plt.subplots(len(rids), 1, figsize=(9, 1.9 * len(rids) + 0.6), squeeze=False,
                             sharey=True)
    names = s.get("recording_names", ())
    from scipy.ndimage import median_filter

    e_all = np.where(s["usable"], s["e"], np.nan)
    lim = np.nanpercentile(np.abs(e_all), 99) * 1.3 if np.isfinite(e_all).any() else 1.0
    for ax, r in zip(axes[:, 0], rids, strict=True):
        sel = s["recording_id"] == r
        t = s["time"][sel]
        e = e_all[sel]                       # NaN where not usable: no lines across gaps
        ec = np.where(s["usable"][sel], s["e_corrected"][sel], np.nan)
        ax.plot(t, e, color="0.6", lw=0.6, label="before")
        ax.plot(t, ec, color="C0", lw=0.6, label="after (held out)")
        ok = np.isfinite(e)
        if ok.sum() > 10:
            k = max(3, int(1.0 / max(np.median(np.diff(t)), 1e-6)) | 1)
            med = np.full(e.size, np.nan)
            med[ok] = median_filter(e[ok], size=k, mode="nearest")
            ax.plot(t, med, color="k", lw=1.2, label="before, 1-s median")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylim(-max(lim, 1.0), max(lim, 1.0))
        ax.set_ylabel("error [kg]")
        ax.set_title(names[r] if r < len(names) else f"recording {r}", fontsize=9, loc="left")
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("Payload error m_est − m_true (instantaneous, r_diff / D; y clipped at 1.3 × "
                 "99th percentile)", fontsize=10)
    _save(fig, path)


def _fig_regimes(d: Diagnosis, path: Path) -> None:
    plt = _plt()
    factors = list(dict.fromkeys(r["factor"] for r in d.where))
    nc = 3
    nr = max(1, int(np.ceil(len(factors) / nc)))
    fig, axes = plt.subplots(nr, nc, figsize=(11, 2.3 * nr + 0.5), squeeze=False)
    for ax, fac in zip(axes.flat, factors, strict=False):
        rows = [r for r in d.where if r["factor"] == fac]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["mean_kg"] for r in rows], 0.4, label="mean", color="C1")
        ax.bar(x + 0.2, [r["rms_kg"] for r in rows], 0.4, label="RMS", color="C0")
        ax.set_xticks(x, [r["level"] for r in rows], fontsize=7, rotation=30, ha="right")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(fac, fontsize=9)
        ax.set_ylabel("kg", fontsize=8)
    for ax in list(axes.flat)[len(factors):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Payload error by regime", fontsize=10)
    _save(fig, path)


def _fig_spectrum(d: Diagnosis, path: Path) -> None:
    plt = _plt()
    sp = d.spectrum
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if sp["f"].size:
        ok = sp["f"] > 0
        ax.semilogy(sp["f"][ok], sp["psd"][ok], color="C0", lw=0.8)
        lo, hi = sp["pendulum_band"]
        ax.axvspan(lo, hi, color="C1", alpha=0.15,
                   label=f"pendulum 0.2–5 m ({100 * sp['pendulum_band_power']:.0f} % of power)")
        if np.isfinite(sp["peak_hz"]):
            ax.axvline(sp["peak_hz"], color="C3", lw=0.8, ls="--",
                       label=f"max above 0.1 Hz: {sp['peak_hz']:.2f} Hz")
        ax.set_xscale("log")
        ax.legend(fontsize=8)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [kg²/Hz]")
    ax.set_title("Spectrum of the payload error (Welch)", fontsize=10)
    _save(fig, path)


def _fig_xcorr(d: Diagnosis, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for i, r in enumerate(d.xcorr):
        c = f"C{i % 10}"
        ax.plot(1000 * r["lags_s"], r["rho"], color=c, lw=0.9,
                label=f"{r['input']} ({1000 * r['best_lag_s']:+.0f} ms)"
                + (" !" if r["misaligned"] else ""))
        ax.plot(1000 * r["best_lag_s"], r["rho_best"], "o", color=c, ms=3)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("lag of the input [ms]")
    ax.set_ylabel("correlation ρ")
    ax.set_title(f"Payload error vs inputs (torque-rate lag {1000 * d.torque_lag_s:+.1f} ms)",
                 fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def _fig_ranking(d: Diagnosis, path: Path) -> None:
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 2]})
    rk = d.ranking
    y = np.arange(len(rk))[::-1]
    a1.barh(y, [100 * max(c.gain, 0.0) for c in rk],
            color=["C2" if c.significant else "0.7" for c in rk])
    a1.set_yticks(y, [c.effect for c in rk], fontsize=7)
    a1.set_xlabel("held-out explained variance, alone [%]")
    a1.set_title("Which effect (green: significant)", fontsize=10)
    rows = [r for r in d.shrink if r["mode"] in ("none", "cumulative")]
    x = np.arange(len(rows))
    a2.bar(x - 0.2, [r["rms_kg"] for r in rows], 0.4, label="RMS", color="C0")
    a2.bar(x + 0.2, [r["worst_cycle_median_kg"] for r in rows], 0.4,
           label="worst cycle median", color="C1")
    a2.set_xticks(x, ["before"] + [f"+{r['effect']}" for r in rows[1:]], fontsize=7,
                  rotation=20, ha="right")
    a2.set_ylabel("held-out payload error [kg]")
    a2.set_title("How far (cumulative corrections)", fontsize=10)
    a2.legend(fontsize=7)
    _save(fig, path)


def _md_table(header: list[str], rows: Iterable[list]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return out


def _f(x, fmt=".1f"):
    return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def diagnosis_summary(diagnosis: Diagnosis) -> dict:
    """The diagnosis' findings as plain data (JSON-ready; arrays and series left out)."""
    d = diagnosis
    return _plain({
        "capacity_kg": d.capacity, "selected": d.selected, "messages": d.messages,
        "ranking": [{"effect": c.effect, "params": c.params, "heldout_gain": c.gain,
                     "p_value": c.p_value, "significant": c.significant,
                     "n_columns": c.n_columns} for c in d.ranking],
        "steps": [[{"effect": c.effect, "heldout_gain": c.gain, "p_value": c.p_value,
                    "significant": c.significant, "transfers": c.transfers} for c in sc]
                  for sc in d.steps],
        "magnitudes": d.magnitudes, "collinear_groups": d.collinear_groups,
        "indistinguishable": {k: [[n, r] for n, r in v] for k, v in d.indistinguishable.items()},
        "shrink": d.shrink, "stages": d.stages,
        "unexplained_fraction": d.unexplained_fraction,
        "structured_unexplained_fraction": d.structured_unexplained_fraction,
        "noise_floor_kg": d.noise_floor_kg, "left_unexplained": d.left_unexplained,
        "torque_lag_s": d.torque_lag_s, "standstill": d.standstill,
        "spectrum": {k: d.spectrum.get(k) for k in ("peak_hz", "pendulum_band_power",
                                                     "pendulum_length_m", "pendulum_excess")},
        "xcorr": [{k: r[k] for k in ("input", "best_lag_s", "rho_best", "rho_0", "misaligned")}
                  for r in d.xcorr],
        "settings": {k: v for k, v in d.settings.items() if k not in ("usable_index", "folds")},
    })


def write_report(diagnosis: Diagnosis, out_dir: str | Path, title: str = "Gap diagnosis"
                 ) -> Path:
    """Write ``report.md``, ``summary.json`` and the figures of :data:`FIGURES` into ``out_dir``.

    Parameters
    ----------
    diagnosis : Diagnosis
    out_dir : str or Path
        Created if missing.
    title : str

    Returns
    -------
    Path
        The Markdown file.
    """
    d = diagnosis
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _fig_time(d, out / FIGURES[0])
    _fig_regimes(d, out / FIGURES[1])
    _fig_spectrum(d, out / FIGURES[2])
    _fig_xcorr(d, out / FIGURES[3])
    _fig_ranking(d, out / FIGURES[4])
    cap = d.capacity
    L = [f"# {title}", ""]
    st = d.settings
    L += [f"{st['n_samples']} usable samples in {st['n_blocks']} blocks of {st['block_s']:g} s, "
          f"{st['n_folds']}-fold block cross-validation with {st['guard_s']:g} s guard bands; "
          f"capacity {cap:g} kg."
          + (f" Fits and scores on the error low-passed at {st['lowpass_hz']:g} Hz."
             if st.get("lowpass_hz") else "")
          + (f" Samples beyond {st['outlier_mad']:g} MAD left out of fits "
             f"({st.get('n_outliers', 0)})." if st.get("outlier_mad") else ""), ""]
    L += ["## Findings", ""]
    if d.selected:
        last = d.shrink[-1]
        first = d.shrink[0]
        L.append(f"- Selected: **{', '.join(d.selected)}**. Held-out payload error RMS "
                 f"{first['rms_kg']:.1f} → {last['rms_kg']:.1f} kg ({first['rms_pct']:.2f} → "
                 f"{last['rms_pct']:.2f} % of capacity), gap closed {last['closed_kg']:.1f} kg "
                 f"({last['closed_pct']:.0f} %).")
    for m in d.messages:
        L.append(f"- {m}")
    L.append(f"- Remaining held-out mean square: {100 * d.unexplained_fraction:.0f} % of the "
             f"initial; structured (above the white-noise floor of {d.noise_floor_kg:.1f} kg "
             f"RMS): {100 * d.structured_unexplained_fraction:.0f} %"
             + (" — **left unexplained**." if d.left_unexplained else "."))
    L.append(f"- Lag of the measured vs the modelled torque rate: "
             f"{1000 * d.torque_lag_s:+.1f} ms.")
    ss = d.standstill or {}
    if np.isfinite(ss.get("share_residual", np.nan)):
        L.append(f"- At standstill (every cylinder slower than "
                 f"{1000 * REGIME_THRESHOLDS['v_still']:g} mm/s): "
                 f"{100 * ss['share_samples']:.0f} % of the samples, "
                 f"{100 * ss['share_residual']:.0f} % of the remaining mean square.")
    L += ["", "## Where", ""]
    L += _md_table(["stage", "RMS"], [[k, _f(v) + (" kg" if k in ("e", "payload_error")
                                                  else " N m")] for k, v in d.stages.items()])
    L += ["", "![payload error vs time](residual_time.png)", "",
          "Regimes with the largest mean error:", ""]
    top = sorted(d.where, key=lambda r: -abs(r["mean_kg"]))[:12]
    L += _md_table(["factor", "level", "n", "mean [kg]", "RMS [kg]", "mean r_diff [N m]"],
                   [[r["factor"], r["level"], r["n"], _f(r["mean_kg"]), _f(r["rms_kg"]),
                     _f(r["mean_r_diff"], ".0f")] for r in top])
    L += ["", "![by regime](regimes.png)", "", "![spectrum](spectrum.png)", ""]
    sp = d.spectrum
    L.append(f"Spectral peak {_f(sp['peak_hz'], '.2f')} Hz; "
             f"{100 * sp['pendulum_band_power']:.0f} % of the power in the pendulum band "
             f"{sp['pendulum_band'][0]:.2f}–{sp['pendulum_band'][1]:.2f} Hz; strongest "
             f"narrow band at a {_f(sp['pendulum_length_m'], '.2f')} m rope "
             f"({_f(sp['pendulum_excess'], '.1f')}× its flanks).")
    L += ["", "![cross-correlation](xcorr.png)", ""]
    L += _md_table(["input", "best lag [ms]", "ρ at best", "ρ at 0", "misaligned"],
                   [[r["input"], f"{1000 * r['best_lag_s']:+.0f}", f"{r['rho_best']:+.2f}",
                     f"{r['rho_0']:+.2f}", "yes" if r["misaligned"] else ""] for r in d.xcorr])
    L += ["", "## Which", "",
          "Each candidate alone, scored on held-out time blocks (EV gain = fraction of the "
          "initial Σe² removed; p: sign-flip test over blocks; significant: p < α/k and gain "
          f"≥ {100 * st['min_gain']:.0f} %, α = {st['alpha']:g}).", ""]
    L += _md_table(["effect", "params", "held-out EV gain [%]", "p", "significant", "columns"],
                   [[c.effect, ", ".join(f"{k}={v:g}" for k, v in c.params.items()) or "—",
                     f"{100 * c.gain:.2f}", f"{c.p_value:.2g}", "yes" if c.significant else "",
                     c.n_columns] for c in d.ranking])
    L += ["", "![ranking and shrink](ranking.png)", ""]
    later = [(k, [c for c in sc if c.significant]) for k, sc in enumerate(d.steps) if k > 0]
    if any(sig for _, sig in later):
        L += ["Later steps of the forward selection (significant candidates on top of the ones "
              "before; *transfers*: the model with it still predicts each lighter known payload "
              "from a fit on the heavier ones" + (", else it is not selected" if st.get("transfer_gate") else "")
              + "):", ""]
        L += _md_table(["step", "effect", "held-out EV gain [%]", "p", "transfers"],
                       [[k + 1, c.effect, f"{100 * c.gain:.2f}", f"{c.p_value:.2g}",
                         "yes" if c.transfers else "no"] for k, sig in later for c in sig])
        L.append("")
    if d.collinear_groups:
        L += ["Cannot be told apart on these data (the others' columns reproduce the selected "
              f"effect's fitted contribution with R² ≥ {st['indistinguishable_r2']:g}):", ""]
        for g in d.collinear_groups:
            L.append(f"- {g[0]} ≈ " + ", ".join(g[1:]))
            for n in g:
                if getattr(SIGNATURES.get(n), "separated_by", ""):
                    L.append(f"  - to single out {n}: {SIGNATURES[n].separated_by}")
        L.append("")
    L += ["## How far", ""]
    for m in d.magnitudes:
        params = ", ".join(f"{k}={v:g}" for k, v in m["params"].items()) or "no parameters"
        coefs = ", ".join(f"{k} = {v:.4g}" for k, v in m["coefficients"].items())
        L.append(f"- **{m['effect']}** ({params}): contribution RMS {m['rms_kg']:.1f} kg, "
                 f"max {m['max_kg']:.1f} kg; coefficients {coefs}"
                 + (f" (at its physical bound: {', '.join(m['at_bound'])})" if m.get("at_bound") else ""))
        if "change" in m:
            ref = ", ".join(f"{k} = {v:.4g}" for k, v in m["reference_coefficients"].items())
            ch = ", ".join(f"{k} = {v:.4g}" for k, v in m["change"].items())
            L.append(f"  - on the reference recordings {ref}; change since the reference {ch}")
    L += ["", "Held-out payload error (per cycle: worst |median| over working cycles):", ""]
    L += _md_table(["correction", "mode", "RMS [kg]", "RMS [% cap]", "worst cycle [kg]",
                    "worst cycle [% cap]", "closed [kg]", "closed [%]"],
                   [[r["step"], r["mode"], _f(r["rms_kg"]), _f(r["rms_pct"], ".2f"),
                     _f(r["worst_cycle_median_kg"]), _f(r["worst_cycle_median_pct"], ".2f"),
                     _f(r["closed_kg"]), _f(r["closed_pct"], ".0f")] for r in d.shrink])
    L.append("")
    md = out / "report.md"
    md.write_text("\n".join(L), encoding="utf-8")
    import json

    (out / "summary.json").write_text(json.dumps(diagnosis_summary(d), indent=1),
                                      encoding="utf-8")
    return md


def diagnose_main(recordings: Iterable, machine, calibration, payload, out_dir, *,
                  make_table: Callable[..., ResidualTable], capacity: float = 2000.0,
                  print_fn: Callable = print, reference: Iterable | None = None,
                  reference_payload=None, **diagnose_kwargs) -> Diagnosis:
    """Body of ``dynweisys diagnose RECORDING… --machine … --calibration … --payload KG -o DIR``.

    Parameters
    ----------
    recordings : iterable
        Recording paths (or loaded recordings), passed one by one to ``make_table``.
    machine, calibration
        Passed through to ``make_table`` (e.g. a machine description path and a calibration
        record path).
    payload : float or sequence of float
        Known payload per recording [kg] (0 for the empty loader); one value for all.
    out_dir : str or Path
        Report directory.
    make_table : callable
        ``make_table(recording, machine=..., calibration=..., payload=kg) -> ResidualTable``:
        runs the Weigher on the recording and returns the residual table (the lead plugs the
        Weigher in here).
    capacity : float
        [kg].
    print_fn : callable
        Where the one-line summary goes.
    reference : iterable, optional
        Recordings of the machine in a reference state (e.g. after commissioning), made into
        tables the same way: the report gives each named effect's coefficients on them and
        its change since (:func:`~dynweisys.gap.diagnose.reference_fit`).
    reference_payload : float or sequence of float
        Their known payloads [kg] (one value for all); required with ``reference``.
    **diagnose_kwargs
        Passed to :func:`~dynweisys.gap.diagnose.diagnose`.

    Returns
    -------
    Diagnosis
    """
    def made(recs, payload):
        recs = list(recs)
        pay = np.broadcast_to(np.asarray(payload, float), (len(recs),))
        return [make_table(r, machine=machine, calibration=calibration, payload=float(p))
                for r, p in zip(recs, pay, strict=True)]
    tables = made(recordings, payload)
    if reference is not None:
        if reference_payload is None:
            raise ValueError("reference recordings need their known payloads (reference_payload)")
        diagnose_kwargs["reference"] = made(reference, reference_payload)
    d = diagnose(tables, capacity, **diagnose_kwargs)
    md = write_report(d, out_dir)
    sel = ", ".join(d.selected) if d.selected else "nothing significant"
    print_fn(f"diagnosis: {sel}; held-out RMS {d.shrink[0]['rms_kg']:.1f} → "
             f"{d.shrink[-1]['rms_kg']:.1f} kg; report {md}")
    return d
