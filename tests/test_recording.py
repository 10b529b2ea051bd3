"""Tests of the recording format (dynweisys.recording)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dynweisys.recording import (
    GroundTruth,
    Recording,
    RecordingFormatError,
    channel_unit,
    load_ground_truth,
    load_recording,
    recording_paths,
    save_ground_truth,
    save_recording,
)


def _rec(n=50, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    ch = {
        "p_boom_a": rng.uniform(0, 250e5, n),
        "p_boom_b": rng.uniform(0, 50e5, n),
        "p_bucket_a": rng.uniform(0, 250e5, n),
        "p_bucket_b": rng.uniform(0, 50e5, n),
        "s3_ax": rng.normal(0, 3, n),
        "s3_gy": rng.normal(0, 0.3, n),
        "s3_dgy": rng.normal(0, 2, n),
        "oil_temp": rng.uniform(290, 350, n),
    }
    ch["s3_ax"][3] = np.nan
    return Recording(t, ch, meta={"machine": "jd683_nsl", "sample_rate": 100.0,
                                  "imu_axes": {"S3": ["ax", "az", "gy"]}, "source": "test"})


def test_round_trip_identical(tmp_path):
    rec = _rec()
    save_recording(rec, tmp_path / "run1")
    back = load_recording(tmp_path / "run1.csv")
    assert back.meta == rec.meta and back.units == rec.units
    assert np.array_equal(back.time, rec.time)
    for k, v in rec.channels.items():
        # unit conversion bar<->Pa, degC<->K costs at most a few ulp (17 digits are written)
        np.testing.assert_allclose(back[k], v, rtol=1e-14, atol=1e-12)
        assert np.array_equal(np.isnan(back[k]), np.isnan(v))
    # unconverted SI channels come back bit for bit
    assert np.array_equal(back["s3_gy"], rec["s3_gy"])


def test_units_at_the_edge(tmp_path):
    rec = Recording([0.0, 0.01], {"p_boom_a": [150e5, 1e5], "oil_temp": [323.15, 273.15],
                                  "s3_ax": [9.81, 0.0], "s3_gy": [0.1, 0], "s3_dgy": [1.0, 2.0]})
    csv_path, json_path = save_recording(rec, tmp_path / "u")
    header, row1 = csv_path.read_text().splitlines()[:2]
    assert header.split(",") == ["time_s", "p_boom_a_bar", "oil_temp_degc", "s3_ax_mps2",
                                 "s3_gy_radps", "s3_dgy_radps2"]
    vals = [float(v) for v in row1.split(",")]
    assert vals[1] == pytest.approx(150.0) and vals[2] == pytest.approx(50.0)
    doc = json.loads(json_path.read_text())
    assert doc["version"] == 1 and doc["columns"]["p_boom_a_bar"] == {"channel": "p_boom_a", "unit": "Pa"}


def test_logger_csv_without_json_and_unknown_columns(tmp_path):
    (tmp_path / "log.csv").write_text(
        "time_s,p_boom_a_bar,s3_gy_degps,engine_rpm,oil_temp_degc\n0,100,57.29577951308232,1500,20\n"
        "0.01,,0,1510,21\n")
    rec = load_recording(tmp_path / "log")
    assert rec["p_boom_a"][0] == pytest.approx(100e5)
    assert np.isnan(rec["p_boom_a"][1])
    assert rec["s3_gy"][0] == pytest.approx(1.0)
    assert rec["engine_rpm"][1] == 1510 and rec.units["engine_rpm"] == "1"
    assert rec["oil_temp"][0] == pytest.approx(293.15)


def test_errors_name_the_column(tmp_path):
    save_recording(_rec(5), tmp_path / "r")
    p = tmp_path / "r.csv"
    lines = p.read_text().splitlines()
    cells = lines[2].split(",")
    cells[2] = "abc"
    lines[2] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingFormatError, match="column 'p_boom_b_bar', row 3"):
        load_recording(tmp_path / "r")
    # a column listed in the JSON but missing from the CSV
    save_recording(_rec(5), tmp_path / "m")
    text = (tmp_path / "m.csv").read_text().replace("s3_dgy_radps2", "something_else")
    (tmp_path / "m.csv").write_text(text)
    with pytest.raises(RecordingFormatError, match="s3_dgy_radps2"):
        load_recording(tmp_path / "m")
    (tmp_path / "nt.csv").write_text("t,p_boom_a_bar\n0,1\n")
    with pytest.raises(RecordingFormatError, match="time_s"):
        load_recording(tmp_path / "nt")
    with pytest.raises(RecordingFormatError, match="no recording CSV"):
        load_recording(tmp_path / "nothing_here")
    (tmp_path / "short.csv").write_text("time_s,p_boom_a_bar\n0,1\n0.01\n")
    with pytest.raises(RecordingFormatError, match="row 3 has 1 values"):
        load_recording(tmp_path / "short")


def test_ground_truth_separate_files(tmp_path):
    t = np.arange(4) * 0.01
    gt = GroundTruth(t, {"payload_mass": np.full(4, 1024.0), "phi_bm": np.linspace(0, -0.1, 4),
                         "force_boom_cyl_l": np.ones(4) * 2e4, "p_boom_a_chamber": np.ones(4) * 1e7},
                     meta={"effects": {"line_drop": {"k": 1.5e9}}, "seed": 3})
    save_recording(_rec(4), tmp_path / "run")
    csv_path, _ = save_ground_truth(gt, tmp_path / "run")
    assert csv_path.name == "run.truth.csv"
    assert "p_boom_a_chamber_bar" in csv_path.read_text().splitlines()[0]
    back = load_ground_truth(tmp_path / "run.csv")
    assert back.meta == gt.meta and back.units["payload_mass"] == "kg"
    np.testing.assert_allclose(back["p_boom_a_chamber"], 1e7)
    assert back.channels.keys() == gt.channels.keys()
    # the recording loader never picks up the truth, also when given the directory
    rec = load_recording(tmp_path)
    assert "payload_mass" not in rec
    with pytest.raises(TypeError):
        save_recording(gt, tmp_path / "bad")


def test_slice_dataframe_and_paths(tmp_path):
    rec = _rec(100)
    s = rec.slice(0.2, 0.295)
    assert len(s) == 10 and s.time[0] == pytest.approx(0.2)
    assert rec.sample_rate == 100.0
    pd = pytest.importorskip("pandas")
    df = rec.to_dataframe()
    assert isinstance(df, pd.DataFrame) and df.shape == (100, 8)
    c, j = recording_paths(tmp_path / "x.json", truth=True)
    assert (c.name, j.name) == ("x.truth.csv", "x.truth.json")
    assert channel_unit("p_lift_b") == "Pa" and channel_unit("whatever") == "1"
    with pytest.raises(ValueError, match="samples"):
        Recording([0, 1], {"p_boom_a": [1.0]})
