"""``ciskit simulate`` in-process: options reach the files, bad options are refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import av
import pytest
import yaml

from capture.coverage import check_coverage
from ciskit.cli import main
from protocols import load_protocol


@pytest.fixture
def tiny_yaml(tmp_path: Path) -> Path:
    raw = yaml.safe_load(Path(load_protocol("demo").source).read_text())
    raw.update(name="tiny", grid={"rows": 1, "cols": 1})
    raw["positions"] = {"training": {"t1": [-0.25, -0.25]}}
    raw["poses"]["yaw_deg"] = [0]
    raw["runs"] = {"position_pose_deg": [0, 0], "pose_region": [1, 1], "pose_positions": ["centre"]}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_simulate_writes_sessions_with_the_asked_video(tiny_yaml: Path, tmp_path: Path, capsys):
    out = tmp_path / "sim"
    args = [
        "simulate",
        str(tiny_yaml),
        "--subjects",
        "2",
        "--out",
        str(out),
        "--width",
        "320",
        "--height",
        "180",
    ]
    args += ["--fps", "24", "--duration-s", "0.25", "--codec", "hevc", "--rotation", "90", "--vfr"]
    args += ["--calibration-views", "1", "--workers", "1", "--seed", "5", "--max-takes", "1"]
    assert main(args) == 0
    assert "2 sessions, 2 takes rendered" in capsys.readouterr().out
    heights = []
    for sid in ("S01-D2", "S02-D2"):
        info = yaml.safe_load((out / sid / "session.yaml").read_text())
        heights.append(info["height_m"])
        video = next((out / sid / "videos").glob("*.mp4"))
        with av.open(str(video)) as c:
            s = c.streams.video[0]
            frames = list(c.decode(s))
            assert (s.codec_context.name, s.width, s.height) == ("hevc", 320, 180)
        assert frames[0].format.name == "yuv420p10le" and frames[0].rotation == 90
        assert len(frames) == 6
        truth = json.loads((out / "truth" / sid / "truth.json").read_text())
        assert truth["video"]["vfr"] and truth["front_camera"]["width"] == 180  # display: portrait
    assert heights[0] != heights[1]


def test_simulate_refuses_bad_options_by_name(tiny_yaml: Path, tmp_path: Path, capsys):
    assert main(["simulate", str(tiny_yaml), "--kinds", "dance", "--out", str(tmp_path)]) == 2
    assert "dance" in capsys.readouterr().err
    assert main(["simulate", str(tiny_yaml), "--field", "S9", "--out", str(tmp_path)]) == 2
    assert "S9" in capsys.readouterr().err
    assert main(["simulate", str(tiny_yaml), "--width", "321", "--out", str(tmp_path)]) == 2
    assert "even" in capsys.readouterr().err
    assert main(["simulate", "sweep", "demo", "--out", str(tmp_path)]) == 2
    assert "PROTOCOL FIELD" in capsys.readouterr().err


def test_simulate_sweep_writes_the_sweep(tmp_path: Path, capsys):
    assert main(["simulate", "sweep", "demo", "D2", "--out", str(tmp_path / "sweep")]) == 0
    for name in ("sweep.csv", "sweep-grid.png", "sweep-pose.png"):
        assert (tmp_path / "sweep" / name).is_file()


@pytest.mark.slow
def test_the_demo_command_makes_complete_sessions(tmp_path: Path, capsys):
    """What `make demo` runs; its time is reported in docs/simulator.md."""
    out = tmp_path / "sessions"
    assert main(["simulate", "demo", "--subjects", "2", "--seed", "7", "--out", str(out)]) == 0
    for sid in ("S01-D2", "S02-D2"):
        assert check_coverage(out / sid).complete
    assert main(["protocol", "check", str(out / "S01-D2")]) == 0
    assert "complete" in capsys.readouterr().out
