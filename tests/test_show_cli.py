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
