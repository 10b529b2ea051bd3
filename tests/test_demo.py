"""The README's main job: ``dynweisys demo`` on the bundled reference loader (issue #8).

The demo simulates a working cycle of the calibrated machine unit with a known 1024 kg payload and
every realistic effect on, weighs the sensor recording with the committed calibration record and
prints the cycle median against the known payload. The bar is the thesis' ±1 % of capacity.
"""

from __future__ import annotations

import re

import numpy as np

from dynweisys.cli import main
from dynweisys.recording import load_ground_truth, load_recording


def test_demo_prints_an_error_within_one_percent_of_capacity(tmp_path, capsys):
    assert main(["demo", "-q", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    m = re.search(r"cycle median\s+([-\d.]+) kg\s+error\s+([-+\d.]+) kg = ([-+\d.]+) % of the (\d+) kg capacity", out)
    assert m, out
    median, err_kg, err_pct, cap = (float(g) for g in m.groups())
    # the printed figures agree with the truth the plant wrote beside the recording
    truth = load_ground_truth(tmp_path / "demo_recording.truth.csv")
    payload = float(np.max(truth.channels["payload_mass"]))
    assert payload == 1024.0
    assert abs(median - payload - err_kg) < 0.15
    assert abs(100.0 * err_kg / cap - err_pct) < 0.01
    assert abs(err_pct) <= 1.0, out
    # and the recording holds sensor channels only (the wall)
    rec = load_recording(tmp_path / "demo_recording.csv")
    assert not any(k.startswith(("payload", "phi_", "chassis")) for k in rec.channels)
    assert (tmp_path / "demo.png").stat().st_size > 10_000
