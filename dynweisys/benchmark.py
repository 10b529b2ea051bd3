"""``dynweisys benchmark``: the thesis' evaluation (chapter 5) reproduced on the plant simulator.

A harness, not estimator code: it simulates working cycles (5.6.1) of the machine with the thesis'
test weights and every realistic effect on, weighs the sensor recordings with the committed
calibration record, and compares with the ground truth. It prints and writes (Markdown + PNGs):

- Table 5.2: median of each cycle, deviation in % of the payload and of the capacity, worst case and
  median per payload, the common system (A.7) beside every row;
- 3-s segment medians (5.6.2): worst case and median;
- time to within ±1 % of capacity after lift-off, with and without IMU (5.5, fig. 5.13);
- friction compensation on/off (5.4);
- CoG variation: a pallet fork with its load shifted over ≈4 m (5.3, test configuration 3);
- the tilted machine (A.5) against the level machine;
- a legal-metrology battery in the manner of OIML R 76 for class IIII with e = 20 kg:
  load position ("eccentricity"), tilt of 5 %, repeatability and discrimination (1.4 e), each in
  e against R 76's maximum permissible error (verification; in service it is twice as large);
- compute figures: samples per second, batch and streaming, on one core, and the peak memory of
  weighing a one-hour recording (batch) and of the streaming weigher.

Targets (issue): worst cycle median ≤ 0.5 % of capacity, 3-s segments ≤ 0.75 %, ±1 % within
0.5 s of lift-off, streaming ≥ 20 000 samples/s. A failed target is a finding, not a reason to tune
the plant.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from .calibration import CalibrationRecord
from .demo import CALIBRATED_UNIT, default_calibration, lifted_mask
from .machine import reference_urdf

__all__ = ["OIML_E", "THESIS_TABLE_5_2", "oiml_mpe", "run_benchmark"]

THESIS_TABLE_5_2 = {
    "payloads": (306, 1024, 1524, 1724),
    "worst_pct_capacity": (0.66, 0.67, 0.51, 0.88),
    "median_pct_capacity": (0.51, 0.16, 0.44, 0.55),
}
"""Thesis Table 5.2: deviation of the cycle medians in % of the 2000 kg capacity."""


#: Verification scale interval of the battery [kg] (class IIII, e = 20 kg, issue #8).
OIML_E = 20.0

#: Block lengths [samples] of the block-streaming speed figures (0.1 s and 1 s at 100 Hz); the
#: streaming target is judged on the last.
STREAM_BLOCKS = (10, 100)


def oiml_mpe(load: float, e: float = OIML_E) -> float:
    """Maximum permissible error at initial verification, OIML R 76-1 Table 6, accuracy class IIII [kg].

    ±0.5 e up to 50 e, ±1 e up to 200 e, ±1.5 e up to 1000 e (in service: twice these).

    >>> [oiml_mpe(m) for m in (306.0, 1024.0, 4000.0, 5000.0)]
    [10.0, 20.0, 20.0, 30.0]
    """
    n = abs(load) / e
    return (0.5 if n <= 50 else 1.0 if n <= 200 else 1.5) * e


def _simulate(urdf, sc, effects, unit=CALIBRATED_UNIT):
    """Run a scenario on the plant (machine unit ``unit``, noise seeded by the scenario's seed):
    (recording, truth)."""
    from .sim.plant import Plant
    from .sim.scenarios import resolve_effects

    plant = Plant(urdf, effects=resolve_effects(effects), as_built=sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=sc.seed, unit=unit)
    return plant.run(sc, progress=False)


def _run(urdf, sc, effects, weigher, unit=CALIBRATED_UNIT):
    """Simulate a scenario and weigh it: (recording, truth, WeighResult, lifted mask)."""
    rec, truth = _simulate(urdf, sc, effects, unit)
    return rec, truth, weigher.run(rec), lifted_mask(truth, rec.time)


def _true_load(truth, n) -> np.ndarray:
    """What the weigher should read: the load plus a tool the machine description does not hold [kg]."""
    ch = truth.channels
    tool = np.asarray(ch.get("tool_mass", np.zeros(n)), dtype=float)[:n]
    return np.asarray(ch["payload_mass"], dtype=float)[:n] + tool


def _median_dev(res, lifted, truth) -> float:
    ok = res.valid & lifted
    if not ok.any():
        return float("nan")
    return float(np.median(res.mass[ok] - _true_load(truth, len(res.time))[ok]))


def cog_variation(urdf, weigher, effects="realistic", seed=0, positions=5, dwell=5.0) -> list[dict]:
    """Test configuration 3 (thesis 5.3): per load position along the fork, the median reading's
    deviation from the true load (fork plus load) [kg]."""
    from .sim.scenarios import configuration_3

    sc = configuration_3(positions=positions, dwell=dwell, seed=seed, urdf_path=urdf)
    rec, truth, res, lifted = _run(urdf, sc, effects, weigher)
    x = np.asarray(truth.channels["payload_cog_x"], dtype=float)[: len(rec.time)]
    true = _true_load(truth, len(rec.time))
    rows = []
    xs = np.unique(np.round(x, 2))
    for xi in xs:
        # the dwell at this position, after the first second (the load has stopped sliding)
        sel = np.abs(x - xi) < 0.005
        idx = np.flatnonzero(sel)
        if idx.size < 150:
            continue
        t0 = rec.time[idx[0]] + 1.0
        sel &= (rec.time >= t0) & res.valid & lifted
        if sel.sum() < 100:
            continue
        rows.append({"load x m": float(xi), "true kg": float(np.median(true[sel])),
                     "deviation kg": float(np.median(res.mass[sel] - true[sel])), "n": int(sel.sum())})
    return rows


def tilt_runs(urdf, weigher, payload, effects="realistic", seed=0, slopes=((0.0, 0.0), (8.0, 4.0))) -> list[dict]:
    """Lift and lower on slopes (pitch°, roll°): median deviation per slope [kg] (A.5)."""
    from .sim.scenarios import tilted_machine

    rows = []
    for sx, sy in slopes:
        sc = tilted_machine(payload_mass=payload, slope_x_deg=sx, slope_y_deg=sy, seed=seed, urdf_path=urdf)
        _, truth, res, lifted = _run(urdf, sc, effects, weigher)
        rows.append({"pitch deg": sx, "roll deg": sy, "deviation kg": _median_dev(res, lifted, truth)})
    return rows


def oiml_battery(urdf, weigher, effects="realistic", seed=0, load=None, repeats=3, e=OIML_E,
                 cog_rows=None) -> list[dict]:
    """The legal-metrology battery (OIML R 76 manner, class IIII, scale interval ``e``).

    Every test is a lift and lower of the boom on the plant (test configuration 1 at one speed):
    repeatability = spread of ``repeats`` lifts of the same load (different noise seeds);
    tilt = difference between the machine tilted by 5 % (2.86°) in pitch and in roll and level;
    discrimination = change of the reading when 1.4 e is added (same seed: same noise), which must
    be at least 1 e; eccentricity = spread over the load positions of :func:`cog_variation`.
    Each result is given in e and compared with the MPE of :func:`oiml_mpe` at that load.
    """
    from .sim.scenarios import configuration_1, tilted_machine

    cap = weigher.lm.spec.capacity
    load = float(round(0.5 * cap / e) * e) if load is None else float(load)

    def lift(mass, s, slope=(0.0, 0.0)):
        if slope == (0.0, 0.0):
            sc = configuration_1(payload_mass=mass, speeds=(0.05,), seed=s, urdf_path=urdf)
        else:
            sc = tilted_machine(payload_mass=mass, slope_x_deg=slope[0], slope_y_deg=slope[1], seed=s,
                                urdf_path=urdf)
        _, truth, res, lifted = _run(urdf, sc, effects, weigher)
        ok = res.valid & lifted
        return float(np.median(res.mass[ok])) if ok.any() else float("nan")

    mpe = oiml_mpe(load, e)
    rows = []
    reps = [lift(load, seed + k) for k in range(repeats)]
    spread = float(np.nanmax(reps) - np.nanmin(reps))
    rows.append({"test": f"repeatability ({repeats} lifts of {load:.0f} kg)", "result e": spread / e,
                 "limit e": mpe / e, "pass": spread <= mpe,
                 "detail": ", ".join(f"{r - load:+.1f}" for r in reps) + " kg"})
    err = [r - load for r in reps]
    rows.append({"test": f"error at {load:.0f} kg (worst of the lifts)", "result e": float(np.nanmax(np.abs(err))) / e,
                 "limit e": mpe / e, "pass": float(np.nanmax(np.abs(err))) <= mpe, "detail": ""})
    deg = float(np.degrees(np.arctan(0.05)))
    for name, slope in (("pitch", (deg, 0.0)), ("roll", (0.0, deg))):
        r = lift(load, seed, slope)
        d = r - reps[0]
        rows.append({"test": f"tilt 5 % ({name} {deg:.2f}°)", "result e": abs(d) / e, "limit e": mpe / e,
                     "pass": abs(d) <= mpe, "detail": f"{d:+.1f} kg against level"})
    extra = 1.4 * e
    r = lift(load + extra, seed)
    d = r - reps[0]
    rows.append({"test": f"discrimination (+1.4 e = {extra:.0f} kg)", "result e": d / e, "limit e": 1.0,
                 "pass": d >= e, "detail": f"reading changed by {d:+.1f} kg (must be ≥ 1 e)"})
    if cog_rows:
        devs = [row["deviation kg"] for row in cog_rows]
        true = float(np.median([row["true kg"] for row in cog_rows]))
        sp = float(np.max(devs) - np.min(devs))
        m_e = oiml_mpe(true, e)
        rows.append({"test": f"eccentricity (load over {len(devs)} fork positions, {true:.0f} kg)",
                     "result e": sp / e, "limit e": m_e / e, "pass": sp <= m_e,
                     "detail": f"spread {sp:.1f} kg, worst {max(devs, key=abs):+.1f} kg"})
    return rows


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def _memory_child(urdf, record, time, channels, seconds, n_stream):
    """Runs in a fresh process: peak RSS before and after weighing (batch, then streaming)."""
    from .recording import Recording
    from .weigher import Weigher

    w = Weigher(urdf, record)
    n0 = len(time)
    dt = float(np.median(np.diff(time)))
    n = int(round(seconds / dt))
    reps = int(np.ceil(n / n0))
    long = Recording(np.arange(n) * dt, {k: np.tile(np.asarray(v), reps)[:n] for k, v in channels.items()}, {})
    base = _peak_rss_mb()
    t0 = _time.perf_counter()
    w.run(long)
    t_batch = _time.perf_counter() - t0
    after_batch = _peak_rss_mb()
    del long
    st = w.stream()
    keys = list(channels)
    for i in range(min(n0, n_stream)):
        st.update({"t": time[i], **{k: channels[k][i] for k in keys}})
    s1 = _peak_rss_mb()
    for i in range(min(n0, n_stream)):
        st.update({"t": time[-1] + dt * (i + 1), **{k: channels[k][i] for k in keys}})
    return n, base, after_batch, t_batch, s1, _peak_rss_mb()


def memory_figures(urdf, record, rec, seconds: float = 3600.0, n_stream: int = 1000) -> list[dict]:
    """Peak memory [MB] of weighing a ``seconds``-long recording in batch (``rec`` tiled to that
    length), and the growth of the streaming weigher's memory over a second run of ``n_stream``
    samples (it should not grow). Measured as the peak resident set size of a fresh process."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn")) as ex:
        n, base, after, t_batch, s1, s2 = ex.submit(
            _memory_child, urdf, record, np.asarray(rec.time), {k: np.asarray(v) for k, v in rec.channels.items()},
            seconds, n_stream).result()
    return [{"form": f"batch, {seconds / 60:.0f} min recording ({n} samples)", "peak RSS MB": after,
             "of which weighing MB": after - base, "time s": t_batch},
            {"form": f"streaming, growth over {n_stream} more samples", "peak RSS MB": s2,
             "of which weighing MB": s2 - s1, "time s": float("nan")}]


def _cycle(urdf, payload, seed, travel_time, effects, unit=CALIBRATED_UNIT):
    from .sim.scenarios import working_cycle

    sc = working_cycle(payload_mass=payload, cycles=1, travel_time=travel_time, seed=seed, urdf_path=urdf)
    return _simulate(urdf, sc, effects, unit)


def _liftoff_times(t, lifted):
    edges = np.flatnonzero(np.diff(lifted.astype(int)) == 1) + 1
    return t[edges]


def run_benchmark(out_dir: str | Path = "benchmark_out", quick: bool = False, seed: int = 0, machine=None,
                  calibration=None, effects: str = "realistic") -> dict:
    """Run the benchmark; returns the tables as data and writes ``out_dir/report.md``.

    Parameters
    ----------
    quick : bool
        One cycle of one payload, three fork positions, two repeats and a 10-min memory
        recording (a few minutes instead of about half an hour).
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
    compute = [{"form": "batch", "samples/s": batch_sps}, {"form": "streaming, sample by sample", "samples/s": stream_sps}]
    block_sps = {}
    for size in STREAM_BLOCKS:   # a logger's frames in blocks: 0.1 s and 1 s at 100 Hz
        st = w.stream()
        t0 = _time.perf_counter()
        for a in range(0, len(rec.time), size):
            st.update_block({"t": rec.time[a:a + size], **{k: rec.channels[k][a:a + size] for k in keys}})
        block_sps[size] = len(rec.time) / (_time.perf_counter() - t0)
        compute.append({"form": f"streaming, blocks of {size} samples", "samples/s": block_sps[size]})
    # CoG variation (5.3), tilted machine (A.5), the OIML battery, memory
    t0 = _time.perf_counter()
    cog_rows = cog_variation(urdf, w, effects, seed, positions=3 if quick else 5)
    tilt_rows = tilt_runs(urdf, w, 1024.0 if 1024 in payloads else float(payloads[0]), effects, seed)
    oiml_rows = oiml_battery(urdf, w, effects, seed, repeats=2 if quick else 3, cog_rows=cog_rows)
    t_sim += _time.perf_counter() - t0
    memory = memory_figures(urdf, record, rec, seconds=600.0 if quick else 3600.0)
    for r in cog_rows:
        r["% capacity"] = 100 * r["deviation kg"] / cap
    for r in tilt_rows:
        r["% capacity"] = 100 * r["deviation kg"] / cap
    # the targets, measured
    worst_cycle = max(r["worst % capacity"] for r in rows)
    worst_seg = max(r["worst % capacity"] for r in seg_rows)
    ttb = [r["with IMU s"] for r in speed_rows]
    ttb_worst = max((x if np.isfinite(x) else np.inf) for x in ttb) if ttb else np.nan
    cog_worst = max(abs(r["% capacity"]) for r in cog_rows) if cog_rows else np.nan
    ratio = [r["common worst % cap"] / r["worst % capacity"] for r in rows
             if np.isfinite(r["common worst % cap"]) and r["worst % capacity"] > 0]
    targets = [
        {"target": "worst cycle median ≤ 0.5 % of capacity", "measured": f"{worst_cycle:.2f} %", "met": worst_cycle <= 0.5},
        {"target": "3-s segments ≤ 0.75 %", "measured": f"{worst_seg:.2f} %", "met": worst_seg <= 0.75},
        {"target": "±1 % of capacity ≤ 0.5 s after lift-off", "measured": f"worst {ttb_worst:.2f} s", "met": ttb_worst <= 0.5},
        {"target": "CoG over the fork positions within ±0.5 %", "measured": f"{cog_worst:.2f} %", "met": cog_worst <= 0.5},
        {"target": "common system ≥ 5× worse", "measured": (f"{min(ratio):.1f}× (worst payload)" if ratio else "—"),
         "met": bool(ratio) and min(ratio) >= 5.0},
        {"target": "streaming ≥ 20 000 samples/s",
         "measured": (f"{stream_sps:.0f} sample by sample, "
                      + ", ".join(f"{v:.0f} in blocks of {k}" for k, v in block_sps.items())),
         "met": block_sps[STREAM_BLOCKS[-1]] >= 20000},
    ]

    rep.heading("Targets (issue #8; a failed target is a finding)")
    rep.table(targets)
    rep.heading("Table 5.2: cycle medians (thesis: worst 0.51–0.88 %, median 0.16–0.55 % of capacity)")
    rep.table(rows)
    rep.heading("3-s segment medians (5.6.2; thesis worst 1.41 % of capacity)")
    rep.table(seg_rows)
    rep.heading("Time to ±1 % of capacity after lift-off (5.5; thesis ≈1 s with IMU, ≥3 s without)")
    rep.table(speed_rows)
    rep.heading("Friction compensation (5.4; thesis ≈75 kg off at 1024 kg uncompensated)")
    rep.table(fric_rows)
    rep.heading("CoG variation (5.3: pallet fork, load shifted along the tines, loader still)")
    rep.table(cog_rows)
    rep.heading("Tilted machine (A.5)")
    rep.table(tilt_rows)
    rep.heading(f"Legal-metrology battery in the manner of OIML R 76, class IIII, e = {OIML_E:.0f} kg")
    rep.text("Limits: R 76-1 Table 6 maximum permissible errors at initial verification (in service twice "
             "as large); discrimination: adding 1.4 e must change the reading by at least 1 e. The plant "
             "runs every realistic effect; the weigher uses the committed calibration record.")
    rep.table(oiml_rows)
    rep.heading("Compute (one core)")
    rep.table(compute)
    rep.table(memory)
    if example is not None:
        res, lifted, m, filt = example
        png = out / "payload_example.png"
        import matplotlib.pyplot as plt

        plt.close(plot_payload(res.time, np.where(lifted, res.mass, np.nan), m, cap, png, common=res.signals["common"],
                               filtered=filt, title=f"working cycle, {m} kg"))
        rep.image(png, "payload over time (fig. 5.3 layout)")
    path = rep.save(out / "report.md")
    print(rep.render(out))
    print(f"simulation took {t_sim:.0f} s; wrote {path}")
    return {"targets": targets, "table_5_2": rows, "segments": seg_rows, "speed": speed_rows, "friction": fric_rows,
            "cog": cog_rows, "tilt": tilt_rows, "oiml": oiml_rows, "compute": compute, "memory": memory,
            "report": path}
