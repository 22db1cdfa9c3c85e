"""Offscreen pictures of recorded episodes: PNG frames and an MP4 (or GIF) of several episodes.

Episodes are replayed from recorded joint positions with mujoco.Renderer on the CPU. MuJoCo
picks its GL backend from $MUJOCO_GL when it is first imported; experiments/evaluate.py sets
`egl` (Mesa's surfaceless EGL on a headless machine, or the NVIDIA driver's) unless the caller
chose one, e.g. MUJOCO_GL=osmesa.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

WIDTH, HEIGHT = 640, 480


class RenderUnavailable(RuntimeError):
    """No offscreen GL context could be made."""


class EpisodeRenderer:
    """Renders scene states of the grasp model with a camera that frames gripper, target and
    obstacle."""

    def __init__(self, model_path=None, width: int = WIDTH, height: int = HEIGHT):
        import mujoco

        from mjx_grasp import scene

        self._mujoco = mujoco
        self.model = scene.load_model(model_path) if model_path else scene.load_model()
        self.data = mujoco.MjData(self.model)
        try:
            self.renderer = mujoco.Renderer(self.model, height, width)
        except Exception as e:  # GL libraries missing or no display: say which
            raise RenderUnavailable(f"offscreen rendering unavailable ({type(e).__name__}: {e}); "
                                    "try MUJOCO_GL=egl or MUJOCO_GL=osmesa") from e
        self._tcp = self.model.site("tcp").id
        self._target = self.model.body("target").id
        self._obstacle = self.model.body("obstacle").id

    def close(self):
        self.renderer.close()

    def _set(self, qpos, mocap_pos):
        self.data.qpos[:] = qpos
        self.data.mocap_pos[:] = mocap_pos
        self._mujoco.mj_forward(self.model, self.data)

    def framing_camera(self, qpos, mocap_pos):
        """A free camera looking at the middle of gripper, target and obstacle, from the
        side, where target and obstacle stand side by side; far enough to hold all three."""
        self._set(qpos, mocap_pos)
        points = np.stack([self.data.site_xpos[self._tcp], self.data.xpos[self._target],
                           self.data.xpos[self._obstacle]])
        cam = self._mujoco.MjvCamera()
        cam.type = self._mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = points.mean(axis=0)
        cam.distance = max(0.6, 2.6 * float(np.max(np.linalg.norm(points - points.mean(0), axis=1))))
        cam.azimuth, cam.elevation = 270.0, -30.0
        return cam

    def frame(self, qpos, mocap_pos, camera, caption: str | None = None) -> np.ndarray:
        self._set(qpos, mocap_pos)
        self.renderer.update_scene(self.data, camera=camera)
        image = self.renderer.render()
        return add_caption(image, caption) if caption else image


def add_caption(image: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(image)
    draw = ImageDraw.Draw(im)
    draw.rectangle([0, 0, im.width, 22], fill=(0, 0, 0))
    draw.text((8, 5), text, fill=(255, 255, 255))
    return np.asarray(im)


def episode_outcome(result: dict, i: int) -> str:
    """'success', 'collision: obstacle' and so on, for episode i of an evaluation result."""
    from mjx_grasp.evaluate.evaluation import COLLISION_KINDS

    if result["success"][i] > 0:
        return "success"
    hit = [k.replace("collision_", "") for k in COLLISION_KINDS if result[k][i] > 0]
    if hit:
        return "collision: " + ", ".join(hit)
    return "no grasp"


def episode_clip(renderer: EpisodeRenderer, qpos_trace, mocap_pos, scene_index: int, steps: int,
                 caption: str, hold: int = 12) -> list[np.ndarray]:
    """Every step of one scene's first episode, the last frame held `hold` extra frames.

    qpos_trace[t] is the state after step t; the step that ends an episode resets the scene,
    so the clip stops one step before it."""
    last = max(1, steps - 1)
    camera = renderer.framing_camera(qpos_trace[0][scene_index], mocap_pos[scene_index])
    frames = [renderer.frame(qpos_trace[t][scene_index], mocap_pos[scene_index], camera,
                             f"{caption} | step {t + 1}") for t in range(last)]
    return frames + [frames[-1]] * hold


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """An MP4 where imageio's ffmpeg plugin is installed (the `video` extra), else an animated
    GIF with Pillow. Returns the path written (its suffix says which)."""
    path = Path(path)
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401

        mp4 = path.with_suffix(".mp4")
        with imageio.get_writer(mp4, fps=fps, codec="libx264", quality=7,
                                macro_block_size=16) as writer:
            for f in frames:
                writer.append_data(f)
        return mp4
    except ImportError:
        from PIL import Image

        gif = path.with_suffix(".gif")
        images = [Image.fromarray(f).convert("P", palette=Image.ADAPTIVE, colors=128) for f in frames]
        images[0].save(gif, save_all=True, append_images=images[1:], loop=0,
                       duration=max(20, round(1000 / fps)))
        return gif


def save_frames(renderer: EpisodeRenderer, qpos_trace, mocap_pos, scene_index: int, steps: int,
                out_dir: Path, every: int = 8) -> list[str]:
    """PNG frames of one episode (paper Fig. 6), every `every` steps."""
    from PIL import Image

    camera = renderer.framing_camera(qpos_trace[0][scene_index], mocap_pos[scene_index])
    paths = []
    for t in list(range(0, steps - 1, every)) + [max(0, steps - 2)]:
        path = Path(out_dir) / f"grasp_frame_{t:03d}.png"
        Image.fromarray(renderer.frame(qpos_trace[t][scene_index], mocap_pos[scene_index],
                                       camera)).save(path)
        paths.append(str(path))
    return paths


def write_gif(frames: list[np.ndarray], path: Path, fps: int, shrink: int = 2, every: int = 2) -> Path:
    """A small looping GIF (each `every`-th frame, 1/`shrink` the size) for a README."""
    from PIL import Image

    path = Path(path).with_suffix(".gif")
    images = [Image.fromarray(f[::shrink, ::shrink]).convert("P", palette=Image.ADAPTIVE, colors=64)
              for f in frames[::every]]
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=round(1000 * every / fps), optimize=True)
    return path
