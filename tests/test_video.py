"""Trial videos (report/video.py): the mp4 has the profile's frame size and one frame per 1/30 s of simulation, in
order, the scan's frames held until their analysis is known; bad video options are refused."""

from types import SimpleNamespace

import numpy as np
import pytest

from wiper_sim.cli import main
from wiper_sim.config import load_scenario
from wiper_sim.report.video import FPS, VIDEO_PROFILES, TrialFilm, video_profile
from wiper_sim.sim.backend import SimBackend


def _read_frames(path):
    import imageio.v2 as imageio

    reader = imageio.get_reader(str(path))
    try:
        return [np.asarray(f) for f in reader]
    finally:
        reader.close()


def _film(tmp_path, profile, phases):
    """Film `phases` ((name, simulated seconds), ...) of a resting arm; returns the film and its frames."""
    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90"]), with_ink=False)
    try:
        film = TrialFilm(backend, tmp_path / f"{profile}.mp4", profile)
        report = film.wrap_progress(None)
        for phase, seconds in phases:
            report(phase, 0.0)
            backend.world.run_for(seconds)
        path = film.finish(SimpleNamespace(vapor=SimpleNamespace(analyses=[])))
    finally:
        backend.close()
    return film, _read_frames(path)


@pytest.mark.parametrize("profile", ["fast", "quality"])
def test_a_video_is_written_at_the_profiles_frame_size(tmp_path, profile):
    film, frames = _film(tmp_path, profile, [("approach", 0.1), ("scan", 0.1), ("wipe", 0.1)])
    width, height = VIDEO_PROFILES[profile].view_size
    # One frame at the start and one per 1/30 s after (the control tick's rounding may add the last one).
    assert len(frames) == film.frames_written == len(film.ticks)
    assert abs(len(frames) - (1 + 0.3 * FPS)) <= 1
    assert all(f.shape == (height, 2 * width, 3) for f in frames)
    assert [t.t_s for t in film.ticks] == sorted(t.t_s for t in film.ticks)
    assert {t.phase for t in film.ticks} == {"approach", "scan", "wipe"}
    assert frames[0].mean() > 5.0  # something was rendered, not a black frame


def test_unknown_video_profile_is_refused():
    with pytest.raises(ValueError, match="allowed: fast, quality"):
        video_profile("pretty")


def test_video_profile_without_video_exits_2(tmp_path, scenarios_dir, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scenarios_dir / "paper_mirror.yaml"), "--video-profile", "fast", "--out", str(out)]) == 2
    assert "--video" in capsys.readouterr().err
    assert not out.exists()
