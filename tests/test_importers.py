"""Tests of dynweisys.importers: logger CSV, MDF4 (written here with asammdf), own format."""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynweisys import importers as I
from dynweisys.recording import Recording, save_recording

MAP = {
    "p_boom_a": ("PressureBoomA", "bar"),
    "p_boom_b": ("PressureBoomB", "kPa"),
    "s3_gy": ("IMU3_GyroY", "deg/s"),
    "s3_ax": ("IMU3_AccX", "g"),
    "oil_temp": ("OilTemp", "degC"),
}


# -------------------------------------------------------------------------------- units
@pytest.mark.parametrize("unit, value, si, expected", [
    ("bar", 1.0, "Pa", 1e5),
    ("kPa", 1.0, "Pa", 1e3),
    ("MPa", 1.0, "Pa", 1e6),
    ("Pa", 7.0, "Pa", 7.0),
    ("psi", 1.0, "Pa", 6894.757),  # NIST SP 811: 1 psi = 6.894 757 kPa
    ("deg", 180.0, "rad", math.pi),
    ("rad", 1.0, "rad", 1.0),
    ("deg/s", 90.0, "rad/s", math.pi / 2),
    ("°/s", 90.0, "rad/s", math.pi / 2),
    ("rad/s", 1.0, "rad/s", 1.0),
    ("m/s²", 2.0, "m/s^2", 2.0),
    ("g", 1.0, "m/s^2", 9.80665),  # standard gravity (CGPM 1901)
    ("degC", 0.0, "K", 273.15),
    ("°C", 100.0, "K", 373.15),
    ("K", 300.0, "K", 300.0),
    ("degF", 212.0, "K", 373.15),
    ("ms", 10.0, "s", 0.01),
])
def test_units_table(unit, value, si, expected):
    v, u = I.to_si([value], unit)
    assert u == si
    assert v[0] == pytest.approx(expected, rel=1e-6)


def test_unknown_unit_names_the_known_ones():
    with pytest.raises(I.ImportFormatError, match="unknown unit 'furlong'.*bar"):
        I.unit_to_si("furlong")
    with pytest.raises(I.ImportFormatError, match="unknown unit 'mpa'"):
        I.unit_to_si("mpa")  # milli- or mega-pascal: must be spelt right


# ---------------------------------------------------------------------------------- CSV
def _frame(n=5):
    t = np.arange(n) * 10.0  # ms
    return pd.DataFrame({
        "Time_ms": t,
        "PressureBoomA": 100.0 + np.arange(n),
        "PressureBoomB": 2000.0 + 10 * np.arange(n),
        "IMU3_GyroY": np.linspace(-90, 90, n),
        "IMU3_AccX": np.linspace(-1, 1, n),
        "OilTemp": np.full(n, 40.0),
        "Unused": np.zeros(n),
    })


def test_csv_mapping_converts_to_si():
    df = _frame()
    rec = I.read_csv(io.StringIO(df.to_csv(index=False)), MAP, time=("Time_ms", "ms"))
    assert isinstance(rec, Recording) and len(rec) == 5
    np.testing.assert_allclose(rec.time, df["Time_ms"] * 1e-3)
    np.testing.assert_allclose(rec["p_boom_a"], df["PressureBoomA"] * 1e5)
    np.testing.assert_allclose(rec["p_boom_b"], df["PressureBoomB"] * 1e3)
    np.testing.assert_allclose(rec["s3_gy"], np.radians(df["IMU3_GyroY"]))
    np.testing.assert_allclose(rec["s3_ax"], df["IMU3_AccX"] * 9.80665)
    np.testing.assert_allclose(rec["oil_temp"], 313.15)
    assert "Unused" not in rec and rec.units["p_boom_a"] == "Pa"
    assert rec.meta["sample_rate"] == pytest.approx(100.0)


def test_csv_german_semicolon_decimal_comma(tmp_path):
    text = "Zeit;PressureBoomA;IMU3_GyroY\n0,00;1.100,5;1,5\n0,01;99,25;-2\n"
    p = tmp_path / "log.csv"
    p.write_text(text)
    rec = I.read_csv(p, {"p_boom_a": ("PressureBoomA", "bar"), "s3_gy": ("IMU3_GyroY", "deg/s")},
                     time="Zeit")
    np.testing.assert_allclose(rec["p_boom_a"], [1100.5e5, 99.25e5])
    np.testing.assert_allclose(rec["s3_gy"], np.radians([1.5, -2.0]))
    np.testing.assert_allclose(rec.time, [0.0, 0.01])
    # semicolons with dot decimals are not mistaken for decimal commas
    rec2 = I.read_csv(io.StringIO("t;PressureBoomA\n0.5;100.5\n1.5;101\n"),
                      {"p_boom_a": ("PressureBoomA", "bar")}, time="t", time_zero=True)
    np.testing.assert_allclose(rec2["p_boom_a"], [100.5e5, 101e5])
    np.testing.assert_allclose(rec2.time, [0.0, 1.0])


def test_csv_missing_channels_error_names_them_all():
    df = _frame().drop(columns=["IMU3_GyroY", "OilTemp"])
    text = df.to_csv(index=False)
    with pytest.raises(I.MissingChannelsError, match=r"s3_gy <- 'IMU3_GyroY', oil_temp <- 'OilTemp'") as ei:
        I.read_csv(io.StringIO(text), MAP, time=("Time_ms", "ms"))
    assert ei.value.missing == {"s3_gy": "IMU3_GyroY", "oil_temp": "OilTemp"}
    with pytest.warns(I.MissingChannelWarning) as rec_w:
        rec = I.read_csv(io.StringIO(text), MAP, time=("Time_ms", "ms"), allow_missing=True)
    assert sorted("IMU3_GyroY" in str(w.message) for w in rec_w) == [False, True]
    assert np.all(np.isnan(rec["s3_gy"])) and len(rec) == 5 and rec.units["s3_gy"] == "rad/s"
    with pytest.raises(I.MissingChannelsError, match="time <- 'time'"):
        I.read_csv(io.StringIO(text), MAP)


def test_csv_unit_must_fit_channel():
    text = _frame().to_csv(index=False)
    with pytest.raises(I.ImportFormatError, match="'p_boom_a' expects Pa.*rad"):
        I.read_csv(io.StringIO(text), {"p_boom_a": ("PressureBoomA", "deg")}, time=("Time_ms", "ms"))


def test_csv_bad_cells_become_nan_with_warning_and_bad_time_raises():
    text = "time,PressureBoomA\n0,100\n0.01,ERR\n0.02,\n0.03,1e400\n"
    with pytest.warns(I.UnparsableCellsWarning, match="1 cell"):
        rec = I.read_csv(io.StringIO(text), {"p_boom_a": ("PressureBoomA", "bar")})
    assert len(rec) == 4
    assert rec["p_boom_a"][0] == 1e7 and np.isnan(rec["p_boom_a"][1:3]).all()
    assert rec["p_boom_a"][3] == np.inf  # out of range passes through: the estimator flags it
    with pytest.raises(I.ImportFormatError, match="time column 'time' has empty or non-numeric cells"):
        I.read_csv(io.StringIO("time,PressureBoomA\n0,1\n,2\n"), {"p_boom_a": ("PressureBoomA", "bar")})
    with pytest.raises(I.ImportFormatError, match="non-decreasing"):
        I.read_csv(io.StringIO("time,PressureBoomA\n1,1\n0,2\n"), {"p_boom_a": ("PressureBoomA", "bar")})


def test_csv_utf8_bom_header(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes("\ufefftime,PressureBoomA\n0,1\n".encode("utf-8"))
    assert I.read_csv(p, {"p_boom_a": ("PressureBoomA", "bar")})["p_boom_a"][0] == 1e5


def test_csv_datetime_time_column():
    text = "stamp,PressureBoomA\n2024-05-01T10:00:00.00,1\n2024-05-01T10:00:00.25,2\n"
    rec = I.read_csv(io.StringIO(text), {"p_boom_a": ("PressureBoomA", "bar")}, time=("stamp", "datetime"))
    np.testing.assert_allclose(rec.time, [0.0, 0.25])


# -------------------------------------------------------------------- property-based CSV
_cell = st.one_of(
    st.floats(-1e6, 1e6, allow_nan=False),  # including negative pressures: out of range
    st.just(math.nan),
    st.sampled_from([1e12, -1e12, 1e300]),  # spikes / out-of-range values
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    data=st.lists(st.tuples(_cell, _cell, _cell), min_size=1, max_size=40),
    keep=st.lists(st.booleans(), min_size=40, max_size=40),
    german=st.booleans(),
    blank=st.booleans(),
)
def test_csv_never_raises_and_keeps_rows(data, keep, german, blank):
    rows = [r for r, k in zip(data, keep, strict=False) if k] or data[:1]  # dropped rows
    idx = [i for i, k in enumerate(keep[: len(data)]) if k] or [0]
    t = np.array(idx[: len(rows)], float) * 0.01  # gaps where rows were dropped
    df = pd.DataFrame(rows, columns=["PressureBoomA", "IMU3_GyroY", "OilTemp"])
    df.insert(0, "time", t)
    sep, dec = (";", ",") if german else (",", ".")
    text = df.to_csv(index=False, sep=sep, decimal=dec, na_rep="" if blank else "nan",
                     float_format="%.17g")
    mapping = {"p_boom_a": ("PressureBoomA", "psi"), "s3_gy": ("IMU3_GyroY", "deg/s"),
               "oil_temp": ("OilTemp", "K")}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # well-formed numbers never warn
        rec = I.read_csv(io.StringIO(text), mapping, sep=sep, decimal=dec)
    assert len(rec) == len(df)
    for ch, (col, unit) in mapping.items():
        raw = df[col].to_numpy(float)
        np.testing.assert_array_equal(np.isnan(rec[ch]), np.isnan(raw))
        np.testing.assert_allclose(rec[ch], I.to_si(raw, unit)[0], rtol=1e-15)
    np.testing.assert_allclose(rec.time, t, rtol=1e-15)


# ---------------------------------------------------------------------------------- MDF
def _write_mdf(path):
    from asammdf import MDF, Signal

    t100 = np.arange(0, 2.0, 0.01)  # pressures at 100 Hz, 0 … 1.99 s
    t50 = 0.005 + np.arange(0, 1.0, 0.02)  # IMU at 50 Hz, shifted, ends at 0.985 s
    mdf = MDF(version="4.10")
    mdf.append([Signal(100.0 + 10.0 * t100, t100, name="PressureBoomA", unit="bar"),
                Signal(5.0 * t100, t100, name="StrokeBoom", unit="mm")])
    mdf.append([Signal(30.0 * t50, t50, name="IMU3_GyroY", unit="deg/s"),
                Signal(np.arange(t50.size, dtype=np.int32), t50, name="Counter", unit="")])
    mdf.save(path, overwrite=True)
    mdf.close()
    return t100, t50


def test_mdf_resampled_to_100hz(tmp_path):
    p = tmp_path / "run.mf4"
    _write_mdf(p)
    rec = I.read_mdf(p, {"p_boom_a": ("PressureBoomA", "bar"), "s3_gy": "IMU3_GyroY",
                         "counter": ("Counter", "1")})
    # union of the spans 0 … 1.99 s at 0.01 s
    assert len(rec) == 200 and rec.time[0] == 0.0
    np.testing.assert_allclose(np.diff(rec.time), 0.01, atol=1e-12)
    assert rec.meta["sample_rate"] == 100.0
    # linear signals: linear interpolation is exact; unit 'deg/s' taken from the file
    np.testing.assert_allclose(rec["p_boom_a"], (100.0 + 10.0 * rec.time) * 1e5, rtol=1e-12)
    gy = rec["s3_gy"]
    inside = (rec.time >= 0.005) & (rec.time <= 0.985 + 1e-12)
    np.testing.assert_allclose(gy[inside], np.radians(30.0 * rec.time[inside]), rtol=1e-9, atol=1e-12)
    assert np.all(np.isnan(gy[~inside]))  # never extrapolated
    # integer channels hold the previous value
    c = rec["counter"][inside]
    assert np.all(c == np.floor((rec.time[inside] - 0.005) / 0.02 + 1e-9))


def test_mdf_master_raster_previous_and_gaps(tmp_path):
    from asammdf import MDF, Signal

    p = tmp_path / "run.mf4"
    t100, t50 = _write_mdf(p)
    rec = I.read_mdf(p, {"s3_gy": ("IMU3_GyroY", "deg/s")}, master="IMU3_GyroY")
    np.testing.assert_allclose(rec.time, t50)
    np.testing.assert_allclose(rec["s3_gy"], np.radians(30.0 * t50))
    hold = I.read_mdf(p, {"s3_gy": ("IMU3_GyroY", "deg/s")}, interpolation="previous", time_zero=True)
    assert hold["s3_gy"][1] == pytest.approx(np.radians(30.0 * 0.005))  # held from t=0.005
    # a 0.5-s dropout is not bridged with the default max_gap = 0.1 s
    tg = np.concatenate([np.arange(0, 1, 0.01), np.arange(1.5, 2, 0.01)])
    q = tmp_path / "gap.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.ones(tg.size), tg, name="P", unit="bar")])
    mdf.save(q, overwrite=True)
    mdf.close()
    r = I.read_mdf(q, {"p_boom_a": ("P", "bar")})
    gap = (r.time > 0.995) & (r.time < 1.495)
    assert np.all(np.isnan(r["p_boom_a"][gap])) and np.all(r["p_boom_a"][~gap] == 1e5)
    assert np.all(I.read_mdf(q, {"p_boom_a": ("P", "bar")}, max_gap=None)["p_boom_a"] == 1e5)


def test_mdf_missing_channels(tmp_path):
    p = tmp_path / "run.mf4"
    _write_mdf(p)
    with pytest.raises(I.MissingChannelsError, match="p_bucket_a <- 'PressureBucketA'.*'PressureBoomA'"):
        I.read_mdf(p, {"p_boom_a": "PressureBoomA", "p_bucket_a": ("PressureBucketA", "bar")})
    with pytest.warns(I.MissingChannelWarning):
        rec = I.read_mdf(p, {"p_boom_a": "PressureBoomA", "p_bucket_a": ("PressureBucketA", "bar")},
                         allow_missing=True)
    assert np.all(np.isnan(rec["p_bucket_a"])) and len(rec) == 200
    with pytest.raises(I.ImportFormatError, match="cannot read as MDF"):
        (tmp_path / "bad.mf4").write_bytes(b"not an mdf file")
        I.read_mdf(tmp_path / "bad.mf4", {"p_boom_a": "P"})


# ---------------------------------------------------------------------------- own format
def test_own_format_and_dispatch(tmp_path):
    rec = Recording(np.arange(4) * 0.01, {"p_boom_a": [1e5, 2e5, np.nan, 3e5], "s3_gy": [0, 0.1, 0.2, 0.3]},
                    meta={"machine": "demo", "sample_rate": 100.0})
    save_recording(rec, tmp_path / "run")
    assert I.read_recording(tmp_path / "run").equals(rec)
    assert I.read_any(tmp_path / "run.csv").equals(rec)
    assert I.read_any(tmp_path).equals(rec)
    _write_mdf(tmp_path / "m.mf4")
    assert len(I.read_any(tmp_path / "m.mf4", {"p_boom_a": "PressureBoomA"})) == 200
    (tmp_path / "logger.csv").write_text("time,PressureBoomA\n0,1\n")
    with pytest.raises(I.ImportFormatError, match="needs a channel mapping"):
        I.read_any(tmp_path / "logger.csv")
    assert I.read_any(tmp_path / "logger.csv", {"p_boom_a": ("PressureBoomA", "bar")})["p_boom_a"][0] == 1e5


def test_mapping_file_and_convert(tmp_path):
    (tmp_path / "log.csv").write_text("Zeit;PressureBoomA;IMU3_GyroY\n0;100,5;90\n10;101;-90\n")
    (tmp_path / "map.toml").write_text(
        'time = ["Zeit", "ms"]\nsep = ";"\n[channels]\np_boom_a = ["PressureBoomA", "bar"]\n'
        's3_gy = ["IMU3_GyroY", "deg/s"]\n')
    mapping, opts = I.load_mapping(tmp_path / "map.toml")
    assert mapping["p_boom_a"] == ("PressureBoomA", "bar") and opts == {"time": ("Zeit", "ms"), "sep": ";"}
    rec, (csv_path, json_path) = I.convert_file(tmp_path / "log.csv", tmp_path / "out" / "run",
                                                tmp_path / "map.toml")
    back = I.read_recording(tmp_path / "out" / "run")
    np.testing.assert_allclose(back["p_boom_a"], [100.5e5, 101e5])
    np.testing.assert_allclose(back["s3_gy"], [np.pi / 2, -np.pi / 2])
    np.testing.assert_allclose(back.time, [0.0, 0.01])
    (tmp_path / "m.json").write_text('{"channels": {"p_boom_a": "P"}, "colour": 1}')
    with pytest.raises(I.ImportFormatError, match="unknown key.*colour"):
        I.load_mapping(tmp_path / "m.json")
    (tmp_path / "n.json").write_text('{"time": ["t", "s"]}')
    with pytest.raises(I.ImportFormatError, match="needs a 'channels' table"):
        I.load_mapping(tmp_path / "n.json")
    _write_mdf(tmp_path / "m.mf4")
    rec, _ = I.convert_file(tmp_path / "m.mf4", tmp_path / "m_out", {"p_boom_a": ("PressureBoomA", "bar")},
                            raster=0.02, sep=";")
    assert len(rec) == 100 and rec.meta["sample_rate"] == 50.0
