"""The second machine (issue #10): the wheel loader with Z-bar kinematics, weighed with its
committed calibration record on its own plant.

The plant (:mod:`dynweisys.sim`, every realistic effect on, the as-built perturbation and the
sensor errors of the calibrated unit) plays the wheel loader; the weigher sees the sensor
recording and ``calibration/wheel_loader_zbar.toml`` only (made by
``scripts/make_reference_calibration.py --machine urdf/wheel_loader_zbar.urdf`` from simulated
calibration manoeuvres). The reference of every assertion is the known payload that the plant
carries (checked against the plant's truth), the target the issue's ±1 % of the rated capacity
(the ``<machine capacity>`` of the URDF) on the working-cycle median while the load is lifted.

The default run weighs one short working cycle; ``DYNWEISYS_SLOW=1`` adds full-length cycles
with several payloads.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from dynweisys.calibration import CalibrationRecord
from dynweisys.demo import lifted_mask
from dynweisys.machine import read_machine_spec
from dynweisys.weigher import Weigher

REPO = Path(__file__).resolve().parents[1]
MACHINE = REPO / "urdf" / "wheel_loader_zbar.urdf"
RECORD = REPO / "calibration" / "wheel_loader_zbar.toml"
TARGET_PCT = 1.0  # issue #10: ±1 % of the capacity


def calibrated_seed(record: CalibrationRecord) -> int:
    """The plant unit (seed: as-built draw and sensor errors) the record was fitted on, from its notes."""
    m = re.search(r"seed (\d+)", record.notes)
    assert m, f"{RECORD} does not say which simulated unit it calibrates: {record.notes!r}"
    return int(m.group(1))


def simulate_cycle(payload: float, seed: int, travel_time: float, cycles: int = 1, effects="realistic"):
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import resolve_effects, working_cycle

    sc = working_cycle(payload_mass=payload, cycles=cycles, travel_time=travel_time, seed=seed, urdf_path=MACHINE)
    plant = Plant(MACHINE, effects=resolve_effects(effects), as_built=sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=seed)
    return plant.run(sc, progress=False)


def cycle_median(rec, truth, record: CalibrationRecord) -> tuple[float, float]:
    """(median reading while the load is lifted [kg], valid fraction of those samples)."""
    res = Weigher(MACHINE, record).run(rec)
    lifted = lifted_mask(truth, rec.time) & (truth.channels["payload_mass"][: len(rec.time)] > 0)
    ok = res.valid & lifted
    assert lifted.sum() > 500, "the cycle never lifted the load"
    return float(np.median(res.mass[ok])), float(ok.sum() / lifted.sum())


@pytest.fixture(scope="module")
def record():
    assert RECORD.is_file(), "make it: python scripts/make_reference_calibration.py --machine urdf/wheel_loader_zbar.urdf"
    rec = CalibrationRecord.from_toml(RECORD)
    assert rec.machine == read_machine_spec(MACHINE).name
    return rec


@pytest.fixture(scope="module")
def capacity():
    return read_machine_spec(MACHINE).capacity


@pytest.fixture(scope="module")
def short_cycle(record, capacity):
    """One short working cycle (2-s travel legs) with 60 % of the capacity on the calibrated unit."""
    payload = float(round(0.6 * capacity))
    rec, truth = simulate_cycle(payload, calibrated_seed(record), travel_time=2.0)
    return payload, rec, truth


def test_record_is_complete_for_the_second_machine(record):
    """Every procedure of the chain is in the record, the time lag included."""
    for key in ("pressure_offsets", "imu", "line_drop", "friction", "reduced_model", "common_system", "time_lag"):
        assert key in record, key
    assert 0.0 <= record.get("time_lag").value("pressure_delay") <= 0.06


def test_short_working_cycle_within_one_percent_of_capacity(short_cycle, record, capacity):
    payload, rec, truth = short_cycle
    lifted = lifted_mask(truth, rec.time)
    np.testing.assert_allclose(truth.channels["payload_mass"][: len(rec.time)][lifted], payload)  # the known weight
    med, valid = cycle_median(rec, truth, record)
    err_pct = 100.0 * (med - payload) / capacity
    print(f"\nwheel loader, short cycle, {payload:.0f} kg: median {med:.1f} kg, error {med - payload:+.1f} kg "
          f"= {err_pct:+.2f} % of {capacity:.0f} kg; valid {valid:.0%}")
    assert valid > 0.5
    assert abs(err_pct) <= TARGET_PCT


def test_gap_diagnosis_report_builds(short_cycle, record, tmp_path):
    """``dynweisys diagnose`` runs on a wheel-loader recording with its machine and record (smoke)."""
    from dynweisys.cli import main
    from dynweisys.recording import save_recording

    payload, rec, _truth = short_cycle
    rp, _ = save_recording(rec, tmp_path / "cycle")
    out = tmp_path / "diagnosis"
    rc = main(["diagnose", str(rp), "--machine", str(MACHINE), "--calibration", str(RECORD),
               "--payload", f"{payload:g}", "-o", str(out)])
    assert rc == 0
    text = (out / "report.md").read_text()
    assert "## Findings" in text
    assert (out / "summary.json").is_file()


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("DYNWEISYS_SLOW"), reason="slow: set DYNWEISYS_SLOW=1")
@pytest.mark.parametrize("fraction,travel_time,cycles", [
    (0.3, 8.0, 2), (0.6, 8.0, 2), (0.9, 8.0, 2), (0.3, 2.0, 1), (0.9, 2.0, 1)])
def test_working_cycles_within_one_percent_of_capacity(record, capacity, fraction, travel_time, cycles):
    """Working cycles over bumps with 30-90 % of the capacity: two full cycles (8-s travel legs)
    and single short ones (2-s legs, where the dump phase weighs more in the median).

    Measured with the record of December 21 (derivative delay, range floor): −0.22 / −0.35 /
    −0.69 % of capacity (two cycles, 750 / 1500 / 2250 kg), −0.42 / −0.45 % (short, 750 /
    2250 kg). The 2250 kg case was an ``xfail`` with the record of 2026-12-13 (−1.09 %); its
    median passes now because its samples with the boom standing read high (+13.7 kg) and
    those with the boom moving low (−31.1 kg, −1.24 %)."""
    payload = float(round(fraction * capacity))
    rec, truth = simulate_cycle(payload, calibrated_seed(record), travel_time=travel_time, cycles=cycles)
    med, valid = cycle_median(rec, truth, record)
    err_pct = 100.0 * (med - payload) / capacity
    print(f"\nwheel loader, {cycles} cycle(s) with {travel_time:.0f}-s legs, {payload:.0f} kg: median {med:.1f} kg, "
          f"error {med - payload:+.1f} kg "
          f"= {err_pct:+.2f} % of {capacity:.0f} kg; valid {valid:.0%}")
    assert valid > 0.5
    assert abs(err_pct) <= TARGET_PCT
