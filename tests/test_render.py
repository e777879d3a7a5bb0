"""`coopjax render`: offscreen frames of the closed loop (OSMesa on a CPU, EGL on a GPU)."""

from __future__ import annotations

import numpy as np
import pytest

import coopjax  # noqa: F401  (picks the GL backend before MuJoCo is imported)
from coopjax import cli, render, scene


def _gl_available() -> bool:
    import mujoco

    try:
        model, _ = scene.load_scene()
        with mujoco.Renderer(model, 32, 32):
            return True
    except Exception:  # noqa: BLE001 (no OpenGL backend on this machine)
        return False


needs_gl = pytest.mark.skipif(not _gl_available(), reason="no offscreen OpenGL (install libosmesa6: .ci/run does)")


@needs_gl
def test_render_writes_frames_that_show_the_scene_and_move(tmp_path, capsys):
    """Three frames of the disturbed case with and without the adaptive laws, under the
    paper's controller and, beside it, the torque-weighted allocation with the freeze law:
    each panel draws the scene (not a blank background), and the load moves between frames."""
    out = tmp_path / "disturb.gif"
    assert cli.main(["render", "--case", "disturb", "--duration", "0.3", "--fps", "10", "--size", "96x72",
                     "--versus", "torque_weighted,freeze", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "side by side" in printed and "('disturb', True) [torque_weighted_freeze]" in printed
    import imageio.v3 as iio

    frames = iio.imread(out)
    assert frames.shape == (3, 72, 4 * 96, 3)
    for panel in (frames[:, :, 96 * k:96 * (k + 1)] for k in range(4)):
        foreground = np.any(panel != render.BACKGROUND, axis=-1)
        assert 0.02 < foreground.mean() < 0.9  # something is drawn, and it is not a blank frame
    study = render.case_study("disturb", duration=0.3)
    states = render.frame_states(study, 3, 10)
    load = np.asarray(scene.load_scene()[1].load_qpos[:3])
    assert np.all(np.isfinite(states.qpos)) and not states.diverged.any()
    assert np.abs(np.diff(states.qpos[:, :, load], axis=1)).max() > 1e-6


def test_render_refuses_bad_requests(tmp_path):
    with pytest.raises(ValueError, match="give either --case"):
        render.case_study()
    with pytest.raises(ValueError, match=r"--case must be one of"):
        render.case_study("dance", duration=0.3)
    with pytest.raises(ValueError, match=r"--out must end in .gif or .mp4"):
        render.write_animation(np.zeros((1, 16, 16, 3), np.uint8), tmp_path / "a.avi", 10)
    assert cli.main(["render", "--case", "disturb", "--size", "big", "--out", str(tmp_path / "a.gif")]) == 2
    assert cli.main(["render", "--case", "disturb", "--versus", "freeze", "--out", str(tmp_path / "a.gif")]) == 2
    assert cli.main(["render", "--case", "disturb", "--versus", "pinv,clamp", "--out", str(tmp_path / "a.gif")]) == 2
    study = render.case_study("disturb", duration=0.3)
    with pytest.raises(ValueError, match="exceed the reference's 30 ticks"):
        render.frame_states(study, 4, 10)
    with pytest.raises(ValueError, match=r"--fps must be in \(0, 100\]"):
        render.render(study, tmp_path / "a.gif", fps=500)
