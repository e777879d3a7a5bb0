"""Watching the closed loop: offscreen MuJoCo frames of a run, as a GIF or an MP4 (`coopjax render`).

Two stages:

* `frame_states`: the closed loop (`rollout.advance`, the same tick as every study) of a
  batch of scenarios, keeping at every frame (each `ticks_per_frame` ticks) the whole
  plant `qpos` and the frame tick's reference x_r and true human wrench f_H.  One jitted
  program: a scan over frames of a scan over the frame's ticks.
* `draw`: each frame through `mujoco.Renderer` on the scene's MjModel, with the
  reference pose of the load as a translucent ghost box and the human force f_H as an
  arrow from the hand (1 cm per N).  Several scenarios are drawn side by side.

`write_animation` writes the frames with imageio (GIF by Pillow; MP4 needs the
``imageio-ffmpeg`` plugin).  Rendering needs an OpenGL context: on a machine without a
display MuJoCo needs ``MUJOCO_GL=egl`` (a GPU) or ``MUJOCO_GL=osmesa`` (a CPU; Debian's
``libosmesa6``) before it is imported; importing coopjax sets one when none is set
(`coopjax._xla.set_gl_backend`), so import coopjax first.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from coopjax import batch
from coopjax import controllers
from coopjax import experiments
from coopjax import load_model
from coopjax import montecarlo
from coopjax import outputs
from coopjax import precision
from coopjax import rollout
from coopjax import scene

#: Arrow length per newton of human force (m/N).
FORCE_SCALE = 0.01
#: Ghost colour of the reference pose (RGBA).
GHOST_RGBA = (0.2, 0.8, 0.3, 0.35)
FORCE_RGBA = (1.0, 0.5, 0.0, 1.0)
#: The scene has no skybox: the empty (black) background is drawn in this colour.
BACKGROUND = (235, 235, 240)


@dataclasses.dataclass(frozen=True)
class Frames:
    """What `frame_states` keeps, per scenario b and frame f.

    qpos: (B, F, nq) the plant's joint positions.  x_ref: (B, F, S) the reference x_r.
    f_h: (B, F, 6) the true human wrench (world frame, N and N m).  diverged: (B, F) the
    scenario's divergence flag.  t: (F,) the frame times (s).
    """

    qpos: np.ndarray
    x_ref: np.ndarray
    f_h: np.ndarray
    diverged: np.ndarray
    t: np.ndarray


@precision.jit(static_argnames=("config", "n_frames", "ticks_per_frame"))
def _frames(config, n_frames, ticks_per_frame, plant, gains, scenarios, reference):
    def one(scenario):
        loop = rollout.initial_loop_state(plant, config, scenario, reference.n_ticks)

        def frame(lp, k):
            ticks = k * ticks_per_frame + jnp.arange(ticks_per_frame, dtype=jnp.int32)
            new, rec = rollout.advance(plant, config, gains, scenario, reference, lp, ticks)
            return new, (lp.plant.qpos, rec.x_ref[0], rec.f_h[0], lp.diverged)
        return jax.lax.scan(frame, loop, jnp.arange(n_frames, dtype=jnp.int32))[1]
    return jax.vmap(one)(scenarios)


def frame_states(study: batch.Study, n_frames: int, ticks_per_frame: int) -> Frames:
    """Run every scenario of `study` for n_frames x ticks_per_frame ticks and keep one
    state per frame (the state at the frame's first tick)."""
    if n_frames < 1 or ticks_per_frame < 1:
        raise ValueError(f"n_frames and ticks_per_frame must be >= 1, got {n_frames} and {ticks_per_frame}")
    n_ticks = study.reference.n_ticks
    if n_frames * ticks_per_frame > n_ticks:
        raise ValueError(f"{n_frames} frames of {ticks_per_frame} ticks exceed the reference's {n_ticks} ticks "
                         f"({n_ticks * study.config.controller.dt:g} s): shorten --duration or lower --fps")
    qpos, x_ref, f_h, diverged = _frames(study.config, n_frames, ticks_per_frame, study.plant, study.gains,
                                         study.scenarios, study.reference)
    t = np.asarray(study.reference.t)[::ticks_per_frame][:n_frames]
    return Frames(*(np.asarray(a) for a in (qpos, x_ref, f_h, diverged)), t=t)


def _add_geom(scn: mujoco.MjvScene, kind, size, pos, mat, rgba) -> mujoco.MjvGeom | None:
    if scn.ngeom >= scn.maxgeom:
        return None
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, kind, np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float).reshape(-1),
                        np.asarray(rgba, np.float32))
    scn.ngeom += 1
    return g


def _camera(model) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = 1.5, 150.0, -20.0
    return cam


#: The smallest panel drawn (pixels a side).
MIN_SIZE = 16


def check_size(width: int, height: int) -> None:
    """Refuse a panel smaller than `MIN_SIZE` pixels a side (``--size``)."""
    if width < MIN_SIZE or height < MIN_SIZE:
        raise ValueError(f"--size: width and height must be >= {MIN_SIZE} pixels, got {width}x{height}")


def draw(frames: Frames, width: int = 320, height: int = 240, model=None,
         index: scene.SceneIndex | None = None) -> np.ndarray:
    """(F, height, width * B, 3) uint8 images: the B scenarios of `frames` side by side,
    each with the reference pose as a ghost box and the human force as an arrow; a panel
    gets a red border from the frame its scenario is flagged diverged on."""
    if model is None or index is None:
        model, index = scene.load_scene()
    else:
        model = copy.copy(model)  # the headlight is set below
    check_size(width, height)
    data = mujoco.MjData(model)
    box = model.geom_size[np.flatnonzero(model.geom_bodyid == index.load_body)[0]]
    n_b, n_f = frames.qpos.shape[:2]
    out = np.zeros((n_f, height, width * n_b, 3), np.uint8)
    cam = _camera(model)
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.6
    with mujoco.Renderer(model, height, width) as renderer:
        for b in range(n_b):
            cam.lookat[:] = frames.x_ref[b, 0, :3]
            for f in range(n_f):
                data.qpos[:] = frames.qpos[b, f]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                scn = renderer.scene
                rot = np.asarray(load_model.rpy_rotation(jnp.asarray(frames.x_ref[b, f, 3:6])))
                _add_geom(scn, mujoco.mjtGeom.mjGEOM_BOX, box, frames.x_ref[b, f, :3], rot, GHOST_RGBA)
                force = frames.f_h[b, f, :3]
                if np.linalg.norm(force) * FORCE_SCALE > 1e-3:
                    g = _add_geom(scn, mujoco.mjtGeom.mjGEOM_ARROW, (0.01, 0.01, 1.0), np.zeros(3), np.eye(3),
                                  FORCE_RGBA)
                    if g is not None:
                        start = data.site_xpos[index.hand_site]
                        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.008, start, start + FORCE_SCALE * force)
                img = renderer.render()
                img[np.all(img == 0, axis=-1)] = BACKGROUND
                out[f, :, b * width:(b + 1) * width] = img
                _stamp(out[f, :, b * width:(b + 1) * width], bool(frames.diverged[b, f]))
    return out


def _stamp(panel: np.ndarray, diverged: bool) -> None:
    """A thin red frame around a panel whose scenario has diverged."""
    if diverged:
        for edge in (np.s_[:3], np.s_[-3:], np.s_[:, :3], np.s_[:, -3:]):
            panel[edge] = (255, 0, 0)


def write_animation(images: np.ndarray, path, fps: float) -> Path:
    """Write (F, H, W, 3) frames as a GIF (looping) or, for a .mp4 path, an MP4."""
    import imageio.v3 as iio

    path = outputs.output_file(path, suffixes=(".gif", ".mp4"))
    suffix = path.suffix.lower()
    with outputs.atomic_path(path) as tmp:  # a kill leaves the old file or the new one
        if suffix == ".gif":
            iio.imwrite(tmp, images, duration=1000.0 / fps, loop=0)
        else:
            try:
                iio.imwrite(tmp, images, fps=fps, codec="libx264", plugin="pyav" if _has("av") else "FFMPEG")
            except Exception as err:  # noqa: BLE001 (the plugin's own errors vary)
                raise ValueError(f"writing {path.name} needs an MP4 writer (pip install imageio-ffmpeg): {err}") from None
    return path


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def case_study(case: str | None = None, person: int | None = None, seed: int = 0,
               controller: controllers.Controller | str = "sigma_500", adaptive=(False, True), duration: float = 10.0,
               dtype=None, backend: str = "jax") -> batch.Study:
    """The scenarios to render: one of the paper's behaviours (`case`), or person `person`
    of the Monte Carlo's sample with `seed`, once per entry of `adaptive` (without / with
    the adaptive laws), on the paper's setup over `duration` seconds, with `controller`
    (`controllers.Controller`, or a gain set's name or file for `controllers.resolve`;
    default the paper's with σ = 500), the physics stepped by `backend`."""
    if (case is None) == (person is None):
        raise ValueError("give either --case (one of the paper's behaviours) or --person (a Monte Carlo index)")
    if not adaptive:
        raise ValueError("adaptive must name at least one case (with and/or without the adaptive laws)")
    if not isinstance(controller, controllers.Controller):
        controller = controllers.resolve(controller, dtype=batch.float_dtype(dtype))
    setup = experiments.paper_setup(duration, dtype, controller, backend=backend)
    if case is not None:
        if case not in experiments.BEHAVIOURS:
            raise ValueError(f"--case must be one of {list(experiments.BEHAVIOURS)}, got {case!r}")
        paper = experiments.paper_study(setup=setup, behaviours=(case,))
        rows = [paper.labels.index((case, a)) for a in adaptive]
        return batch.Study.of(setup, batch.take(paper.scenarios, rows), [paper.labels[r] for r in rows])
    if person < 0:
        raise ValueError(f"--person must be >= 0, got {person}")
    one = batch.take(montecarlo.sample_scenarios(seed, person + 1, dtype=setup.dtype), [person] * len(adaptive))
    one = dataclasses.replace(one, adaptive=np.asarray(adaptive))
    return batch.Study.of(setup, one, [(person, a) for a in adaptive])


def join_frames(parts: list[Frames]) -> Frames:
    """The scenarios of several `Frames` of the same frame times as one (panels in order)."""
    for p in parts[1:]:
        if p.t.shape != parts[0].t.shape or not np.array_equal(p.t, parts[0].t):
            raise ValueError("frames to join must share their frame times")
    return Frames(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("qpos", "x_ref", "f_h", "diverged")),
                  t=parts[0].t)


def render(study: batch.Study, out, fps: float = 20.0, width: int = 320, height: int = 240,
           others: tuple[batch.Study, ...] = ()) -> Path:
    """Run `study` (and the studies `others`, e.g. the same case under another controller),
    draw their scenarios side by side at `fps` frames per second of simulated time (over
    the reference's whole duration) and write them to `out`."""
    check_size(width, height)
    outputs.output_file(out, suffixes=(".gif", ".mp4"))  # refused now, not after the run
    dt = study.config.controller.dt
    if not 0 < fps <= 1 / dt:
        raise ValueError(f"--fps must be in (0, {1 / dt:g}] (the control rate), got {fps}")
    per = max(1, round(1 / (fps * dt)))
    frames = join_frames([frame_states(s, study.reference.n_ticks // per, per) for s in (study, *others)])
    return write_animation(draw(frames, width, height), out, 1 / (per * dt))
