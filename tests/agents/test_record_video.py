"""Recording a trained agent: ``fara-gym evaluate --agent FOLDER --video`` is the one
command that records a project run (or an RL-Zoo run folder) on the env it was trained
with, from the options its config.json (or the Zoo's config.yml) holds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("moviepy")

from fara_app.cli import main  # noqa: E402

PRETRAINED = Path(__file__).resolve().parents[2] / "agents" / "pretrained" / "residual_sac"


@pytest.mark.integration  # renders and encodes 0.3 s of video per candidate (~15 s)
def test_evaluate_video_records_a_trained_agent(tmp_path, capsys):
    out = tmp_path / "video"
    code = main(["evaluate", "--agent", str(PRETRAINED), "--video", "--duration", "0.3",
                 "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    movie = out / "videos" / "residual_sac.mp4"
    data = json.loads((out / "evaluation.json").read_text())
    assert movie.is_file() and movie.stat().st_size > 1000
    assert "videos/residual_sac.mp4" in data["files"]  # published with the evaluation
    import imageio_ffmpeg  # moviepy's reader

    frames = imageio_ffmpeg.count_frames_and_secs(str(movie))[0]
    assert frames >= 5  # 0.3 s at the 25 fps default: 7 or 8 frames
