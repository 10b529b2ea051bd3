"""The side-view drawing and the ``dynweisys show`` command (writes to a temporary file)."""

from __future__ import annotations

import pytest

from dynweisys.cli import main
from dynweisys.machine import machine_urdfs


@pytest.mark.parametrize("urdf", machine_urdfs(), ids=lambda p: p.stem)
def test_show_writes_png_and_prints_pose(tmp_path, capsys, urdf):
    out = tmp_path / "loader.png"
    assert main(["show", str(urdf), "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    text = capsys.readouterr().out
    assert "m_Sum" in text and "stroke" in text


def test_show_strokes_pose_round_trip(tmp_path, capsys):
    assert main(["show", "--strokes", "1.167,1.202", "-o", str(tmp_path / "a.png")]) == 0
    text = capsys.readouterr().out
    assert "boom stroke = 1167.0 mm" in text and "bucket stroke = 1202.0 mm" in text


def test_show_rejects_unreachable_pose(tmp_path, capsys):
    assert main(["show", "--pose", "80,0", "-o", str(tmp_path / "a.png")]) == 2
    assert "outside the range" in capsys.readouterr().err
    assert not (tmp_path / "a.png").exists()


def test_show_rejects_bad_numbers():
    with pytest.raises(SystemExit, match="comma-separated"):
        main(["show", "--pose", "abc"])


def test_weigh_and_diagnose_commands_on_a_plant_recording(tmp_path, capsys, plant_lift):
    from dynweisys.recording import save_recording

    rec, _ = plant_lift
    path = save_recording(rec, tmp_path / "lift.csv")
    path = path[0] if isinstance(path, tuple) else path
    out = tmp_path / "payload.csv"
    assert main(["weigh", str(path), "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == len(rec.time) + 1  # header + one row per input row
    assert "with a payload" in capsys.readouterr().out
    rep = tmp_path / "diag"
    assert main(["diagnose", str(path), "--payload", "1024", "-o", str(rep)]) == 0
    text = (rep / "report.md").read_text()
    assert text.startswith("# Gap diagnosis") and "usable samples" in text
    assert (rep / "summary.json").is_file()
