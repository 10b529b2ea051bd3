"""The main job: simulate a working cycle of a loader with a known payload and weigh it.

This is a harness, not estimator code: it runs the plant simulator (:mod:`dynweisys.sim`) as "the
real loader", hands the weigher only the sensor recording, and compares the result with the
ground truth afterwards.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .calibration import CalibrationRecord
from .machine import read_machine_spec, reference_urdf

__all__ = ["CALIBRATED_UNIT", "default_calibration", "lifted_mask", "run_demo"]

#: The simulated machine unit the committed calibration records were made on
#: (``scripts/make_reference_calibration.py --seed 1``: its as-built draw and sensor errors). A
#: record belongs to one machine, so the demo and the benchmark weigh that unit, recorded again
#: with other noise and other manoeuvres.
CALIBRATED_UNIT = 1


def default_calibration(urdf_path: str | Path | None = None) -> Path | None:
    """The committed calibration record ``calibration/<machine name>.toml``, if there is one."""
    spec = read_machine_spec(urdf_path or reference_urdf())
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "calibration" / f"{spec.name}.toml", here / "data" / "calibration" / f"{spec.name}.toml"):
        if cand.is_file():
            return cand
    return None


def lifted_mask(truth, recording_time) -> np.ndarray:
    """Samples at which the true payload hangs free (truth only; for evaluation)."""
    ch = truth.channels
    n = len(recording_time)
    if "payload_supported" in ch:  # 1 while the loader carries the load
        return np.asarray(ch["payload_supported"], dtype=float)[:n] > 0.5
    if "load_ground_force" in ch:
        return np.asarray(ch["load_ground_force"], dtype=float)[:n] <= 1.0
    return np.ones(n, dtype=bool)


def run_demo(machine: str | Path | None = None, calibration: str | Path | None = None, payload: float = 1024.0,
             seed: int = 0, out_dir: str | Path = ".", effects: str = "realistic", travel_time: float = 4.0,
             progress: bool = False, unit: int | None = CALIBRATED_UNIT) -> dict:
    """Simulate one working cycle (thesis 5.6.1) with a known payload, weigh it, plot it.

    Parameters
    ----------
    machine : path, optional
        URDF (default: the reference loader).
    calibration : path, optional
        Calibration record (default: the committed ``calibration/<machine>.toml``; nominal values
        when there is none).
    payload : float
        Known payload [kg].
    seed : int
        Seed of the scenario and of the sensor noise.
    unit : int or None
        The simulated machine unit (as-built draw, sensors' realised errors): by default the one
        the committed records were calibrated on (:data:`CALIBRATED_UNIT`); None = ``seed``, a
        machine the record was not made for.
    out_dir : path
        Where ``demo.png``, ``demo.csv`` (the weigher's output) and the recording go.
    effects : str
        Plant effects (``"realistic"``: every effect of the registry at a realistic magnitude).

    Returns
    -------
    dict
        ``payload``, ``cycle_median`` [kg], ``error_kg``, ``error_pct_capacity``, ``common_median``,
        ``capacity``, ``plot``, ``csv``, ``valid_fraction``.
    """
    from .filters import continuous_median
    from .recording import save_ground_truth, save_recording
    from .report import plot_payload
    from .sim.plant import Plant
    from .sim.scenarios import resolve_effects, working_cycle
    from .weigher import Weigher

    urdf = Path(machine) if machine else reference_urdf()
    cal = calibration if calibration is not None else default_calibration(urdf)
    record = CalibrationRecord.from_toml(cal) if cal is not None else None
    sc = working_cycle(payload_mass=payload, cycles=1, travel_time=travel_time, seed=seed, urdf_path=urdf)
    plant = Plant(urdf, effects=resolve_effects(effects), as_built=sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=seed, unit=unit)
    rec, truth = plant.run(sc, progress=progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_recording(rec, out / "demo_recording.csv")
    save_ground_truth(truth, out / "demo_recording.truth.csv")
    weigher = Weigher(urdf, record)
    res = weigher.run(rec)
    cap = weigher.lm.spec.capacity
    lifted = lifted_mask(truth, rec.time) & (truth.channels["payload_mass"][: len(rec.time)] > 0)
    ok = res.valid & lifted
    med = float(np.median(res.mass[ok])) if ok.any() else float("nan")
    common = res.signals["common"]
    cm = float(np.nanmedian(common[lifted])) if np.isfinite(common[lifted]).any() else float("nan")
    filt = continuous_median(res.time, res.mass, res.valid, lifted)
    fig = plot_payload(res.time, np.where(lifted, res.mass, np.nan), payload, cap, out / "demo.png",
                       common=common, filtered=filt,
                       title=f"{weigher.lm.spec.name}: working cycle, {payload:.0f} kg "
                             f"({'calibrated' if record else 'nominal parameters'})")
    import matplotlib.pyplot as plt

    plt.close(fig)
    png = out / "demo.png"
    csv = res.to_csv(out / "demo.csv")
    return {"machine": weigher.lm.spec.name, "payload": payload, "cycle_median": med, "error_kg": med - payload,
            "error_pct_capacity": 100 * (med - payload) / cap, "common_median": cm, "capacity": cap,
            "plot": png, "csv": csv, "valid_fraction": float(ok.sum() / max(lifted.sum(), 1)),
            "calibration": str(cal) if cal else None}
