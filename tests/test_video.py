"""`linmpc sim --video`: a closed-loop run rendered by MuJoCo offscreen and written as a GIF."""
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from linmpc.runtime.cli import cli
from linmpc.runtime.video import FPS, SIZE

from conftest import robot

pytestmark = pytest.mark.builds_c


def test_a_half_second_clip_has_its_frames_its_size_and_motion(tmp_path):
    video = tmp_path / "baxter_ct.gif"
    result = CliRunner().invoke(cli, ["sim", "baxter", "--method", "ct", "--plant", "mujoco",
                                      "--duration", "0.5", "--video", str(video)])
    assert result.exit_code == 0, result.output
    frames = int(round(0.5 * FPS)) + 1
    assert f"wrote {video}: {frames} frames of {SIZE[0]}x{SIZE[1]} px" in result.output
    with Image.open(video) as gif:
        assert gif.size == SIZE
        images = []
        for index in range(gif.n_frames):
            gif.seek(index)
            images.append(np.asarray(gif.convert("RGB"), dtype=float))
    # the arm moves: the GIF keeps the frames that differ (it merges equal neighbours), and the
    # last differs from the first by more than the caption
    assert 2 <= len(images) <= frames
    assert np.mean(np.abs(images[-1][30:] - images[0][30:])) > 0.05
    assert not list(tmp_path.glob(".*partial"))


def test_a_video_is_a_gif_and_a_test_must_exist(tmp_path):
    result = CliRunner().invoke(cli, ["sim", "baxter", "--video", str(tmp_path / "v.mp4"), "--duration", "0.1"])
    assert result.exit_code == 2 and "videos are written as GIF" in result.output
    result = CliRunner().invoke(cli, ["sim", "baxter", "--test", "9", "--video", str(tmp_path / "v.gif")])
    assert result.exit_code == 2 and "baxter has 4 step tests" in result.output


def test_the_payload_appears_at_the_pick_up_and_the_goal_marker_follows_the_goal():
    from linmpc.runtime.video import frames
    rob = robot("baxter")
    t = np.arange(0.0, 0.401, 0.01)
    q = np.tile(rob.q_start, (len(t), 1))             # the arm still: only the drawing changes
    goals = np.where((t < 0.3)[:, None], rob.q_start, rob.q_start + 0.5)
    images = [np.asarray(image, dtype=float)[30:] for image in
              frames(rob, t, q, goals, "test", payload=([0.0, 0.0, 0.05], 0.15))]
    change = [float(np.mean(np.abs(b - a))) for a, b in zip(images, images[1:])]
    # frames 0.00 .. 0.40 s at 25 a second: the payload drawn from the fourth (0.16 s), the goal
    # moved at the eighth (0.32 s); nothing else changes
    assert len(images) == 11
    assert [i + 1 for i, c in enumerate(change) if c > 1e-3] == [4, 8]
