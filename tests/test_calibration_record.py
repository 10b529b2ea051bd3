"""Round trip of calibration records through TOML, and their error paths."""

import numpy as np
import pytest

from dynweisys.calibration import CalibrationEntry, CalibrationRecord, CalibrationRecordError


def test_round_trip_identical(tmp_path):
    rec = CalibrationRecord("jd683_nsl")
    rec.add("reduced_model", CalibrationEntry(
        "ReducedModelCalibration (4.6.2)", {"l_cog_sum": (1.7412345678901234, "m"), "offset": (np.array([0.1, -0.2, 0.3]), "m/s^2"),
                                             "n": (np.int64(3), "-")},
        recordings=["a.csv", "b.csv"], quality={"rms": np.float64(12.5), "n_samples": 4000}, warnings=["too fast"]))
    p = rec.to_toml(tmp_path / "calibration" / "x.toml")
    back = CalibrationRecord.from_toml(p)
    assert back.to_dict() == rec.to_dict()
    assert back.get("reduced_model", "l_cog_sum") == 1.7412345678901234  # bit-identical float
    assert back.get("reduced_model", "offset") == [0.1, -0.2, 0.3]
    assert back.get("reduced_model").warnings == ["too fast"]


def test_errors(tmp_path):
    rec = CalibrationRecord("m")
    with pytest.raises(CalibrationRecordError, match="no 'friction' entry"):
        rec.get("friction")
    assert rec.get("friction", default=None) is None
    with pytest.raises(CalibrationRecordError, match="no calibration record"):
        CalibrationRecord.from_toml(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("format_version = 1\nmachine = [")
    with pytest.raises(CalibrationRecordError, match="not valid TOML"):
        CalibrationRecord.from_toml(tmp_path / "bad.toml")
    (tmp_path / "v.toml").write_text("format_version = 99\nmachine = 'm'\n")
    with pytest.raises(CalibrationRecordError, match="format_version"):
        CalibrationRecord.from_toml(tmp_path / "v.toml")
