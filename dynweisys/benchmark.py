"""``dynweisys benchmark``: the thesis' evaluation (chapter 5) reproduced on the plant simulator.

A harness, not estimator code: it simulates working cycles (5.6.1) of the machine with the thesis'
test weights and every realistic effect on, weighs the sensor recordings with the committed
calibration record, and compares with the ground truth. It prints and writes (Markdown + PNGs):

- Table 5.2: median of each cycle, deviation in % of the payload and of the capacity, worst case and
  median per payload, the common system (A.7) beside every row;
- 3-s segment medians (5.6.2): worst case and median;
- time to within ±1 % of capacity after lift-off, with and without IMU (5.5, fig. 5.13);
- friction compensation on/off (5.4);
- compute figures: samples per second, batch and streaming, on one core.

Targets (issue): worst cycle median ≤ 0.5 % of capacity, 3-s segments ≤ 0.75 %, ±1 % within
0.5 s of lift-off, streaming ≥ 20 000 samples/s. A failed target is a finding, not a reason to tune
the plant.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from .calibration import CalibrationRecord
from .demo import default_calibration, lifted_mask
from .machine import reference_urdf

__all__ = ["THESIS_TABLE_5_2", "run_benchmark"]

THESIS_TABLE_5_2 = {
    "payloads": (306, 1024, 1524, 1724),
    "worst_pct_capacity": (0.66, 0.67, 0.51, 0.88),
    "median_pct_capacity": (0.51, 0.16, 0.44, 0.55),
}
"""Thesis Table 5.2: deviation of the cycle medians in % of the 2000 kg capacity."""


def _cycle(urdf, payload, seed, travel_time, effects):
    from .sim.plant import Plant
    from .sim.scenarios import resolve_effects, working_cycle

    sc = working_cycle(payload_mass=payload, cycles=1, travel_time=travel_time, seed=seed, urdf_path=urdf)
    plant = Plant(urdf, effects=resolve_effects(effects), as_built=sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=seed)
    return plant.run(sc, progress=False)


def _liftoff_times(t, lifted):
    edges = np.flatnonzero(np.diff(lifted.astype(int)) == 1) + 1
    return t[edges]


def run_benchmark(out_dir: str | Path = "benchmark_out", quick: bool = False, seed: int = 0, machine=None,
                  calibration=None, effects: str = "realistic") -> dict:
    """Run the benchmark; returns the tables as data and writes ``out_dir/report.md``.

    Parameters
    ----------
    quick : bool
        One cycle of one payload (a few minutes instead of about half an hour).
    """
    from .filters import continuous_median, segment_medians, time_to_band
    from .report import MarkdownReport, plot_payload
    from .weigher import Weigher

    urdf = Path(machine) if machine else reference_urdf()
    cal = calibration if calibration is not None else default_calibration(urdf)
    record = CalibrationRecord.from_toml(cal) if cal is not None else None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    payloads = (1024,) if quick else THESIS_TABLE_5_2["payloads"]
    n_cycles = 1 if quick else 3
    w = Weigher(urdf, record)
    w_nofr = Weigher(urdf, record, friction=False)
    w_noimu = Weigher(urdf, record, use_imu=False)
    cap = w.lm.spec.capacity
    rows, seg_rows, speed_rows, fric_rows = [], [], [], []
    rep = MarkdownReport(f"dynweisys benchmark: {w.lm.spec.name}")
    rep.text(f"Plant effects: `{effects}`; calibration: `{cal}`; capacity {cap:.0f} kg; seed {seed}.")
    t_sim = 0.0
    example = None
    for m in payloads:
        devs, cdevs, segdev = [], [], []
        for c in range(n_cycles):
            t0 = _time.perf_counter()
            rec, truth = _cycle(urdf, m, seed + 100 * c + int(m), 4.0 if quick else 6.0, effects)
            t_sim += _time.perf_counter() - t0
            lifted = lifted_mask(truth, rec.time)
            res = w.run(rec)
            ok = res.valid & lifted
            med = float(np.median(res.mass[ok])) if ok.any() else np.nan
            devs.append(med - m)
            com = res.signals["common"][lifted]
            cdevs.append(float(np.nanmedian(com)) - m if np.isfinite(com).any() else np.nan)
            for s in segment_medians(res.time, res.mass, res.valid, lifted):
                segdev.append(s.median - m)
            filt = continuous_median(res.time, res.mass, res.valid, lifted)
            r2 = w_noimu.run(rec)
            filt2 = continuous_median(r2.time, r2.mass, r2.valid, lifted)
            for t_lo in _liftoff_times(res.time, lifted):
                sel = (res.time >= t_lo) & lifted
                speed_rows.append({"payload kg": m, "with IMU s": time_to_band(res.time[sel], filt[sel], m, 0.01 * cap, t0=t_lo),
                                   "w/o IMU s": time_to_band(r2.time[sel], filt2[sel], m, 0.01 * cap, t0=t_lo)})
            rn = w_nofr.run(rec)
            okn = rn.valid & lifted
            fric_rows.append({"payload kg": m, "cycle": c, "compensated kg": med - m,
                              "uncompensated kg": float(np.median(rn.mass[okn])) - m if okn.any() else np.nan})
            if example is None:
                example = (res, lifted, m, filt)
        a = np.abs(np.array(devs))
        ca = np.abs(np.array(cdevs))
        sa = np.abs(np.array(segdev)) if segdev else np.array([np.nan])
        rows.append({"payload kg": m, "cycles": n_cycles,
                     "worst % payload": 100 * np.nanmax(a) / m, "median % payload": 100 * np.nanmedian(a) / m,
                     "worst % capacity": 100 * np.nanmax(a) / cap, "median % capacity": 100 * np.nanmedian(a) / cap,
                     "common worst % cap": 100 * np.nanmax(ca) / cap if np.isfinite(ca).any() else np.nan})
        seg_rows.append({"payload kg": m, "segments": int(np.isfinite(sa).sum()),
                         "worst % capacity": 100 * np.nanmax(sa) / cap, "median % capacity": 100 * np.nanmedian(sa) / cap})
    # compute figures on the last recording
    t0 = _time.perf_counter()
    w.run(rec)
    batch_sps = len(rec.time) / (_time.perf_counter() - t0)
    st = w.stream()
    keys = list(rec.channels)
    n_s = min(len(rec.time), 1500)
    t0 = _time.perf_counter()
    for i in range(n_s):
        st.update({"t": rec.time[i], **{k: rec.channels[k][i] for k in keys}})
    stream_sps = n_s / (_time.perf_counter() - t0)
    compute = [{"form": "batch", "samples/s": batch_sps}, {"form": "streaming", "samples/s": stream_sps}]

    rep.heading("Table 5.2: cycle medians (thesis: worst 0.51–0.88 %, median 0.16–0.55 % of capacity)")
    rep.table(rows)
    rep.heading("3-s segment medians (5.6.2; thesis worst 1.41 % of capacity)")
    rep.table(seg_rows)
    rep.heading("Time to ±1 % of capacity after lift-off (5.5; thesis ≈1 s with IMU, ≥3 s without)")
    rep.table(speed_rows)
    rep.heading("Friction compensation (5.4; thesis ≈75 kg off at 1024 kg uncompensated)")
    rep.table(fric_rows)
    rep.heading("Compute (one core)")
    rep.table(compute)
    if example is not None:
        res, lifted, m, filt = example
        png = out / "payload_example.png"
        import matplotlib.pyplot as plt

        plt.close(plot_payload(res.time, np.where(lifted, res.mass, np.nan), m, cap, png, common=res.signals["common"],
                               filtered=filt, title=f"working cycle, {m} kg"))
        rep.image(png.name, "payload over time (fig. 5.3 layout)")
    path = rep.save(out / "report.md")
    print(rep.render(out))
    print(f"simulation took {t_sim:.0f} s; wrote {path}")
    return {"table_5_2": rows, "segments": seg_rows, "speed": speed_rows, "friction": fric_rows, "compute": compute,
            "report": path}
