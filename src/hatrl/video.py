"""Watch a policy: a run's deterministic episodes rendered headless into an MP4 or a GIF.

Locomotion is judged by watching it: a return of 950 can be an ant walking to its goals or an ant standing still.
:func:`record_video` renders a run's policy with the task's tracking camera (it follows the torso), the ant's goal
marker (the red disc) and its goal arc (pink spheres where the next goal can be drawn, around the torso), and
draws the episode, the step, the return so far and the task's own measure (goals reached, or distance and
obstacles passed) on every frame. MP4 goes through imageio's ffmpeg plugin (the ``imageio-ffmpeg`` wheel ships
the binary), GIF through Pillow. Rendering is MuJoCo's offscreen OpenGL: headless machines need
``MUJOCO_GL=egl`` (Mesa's EGL), which :func:`record_video` sets when nothing else is set.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from hatrl.errors import ConfigError

FORMATS = (".mp4", ".gif")
"""The video containers :func:`record_video` writes, chosen by the file name's suffix."""
GIF_COLORS = 64
"""Colors of a GIF frame, chosen by Pillow's octree quantizer: it keeps the robot's and the markers' colors (Pillow's
default for GIFs, a 256-color median cut, spends them on the floor's grays and turns the robot gray when fewer)
and a frame of the checkered floor compresses better."""


class RenderError(ConfigError):
    """MuJoCo could not render (no OpenGL context): the message says how to get one."""


MIN_TEXT_PX = 12
"""The overlay's smallest font size in pixels: legible in a 240x180 clip as the README shows it (at 10 px, the
size the height alone gave there, the text was ~7 px high and the title ran past the frame's edge)."""


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()


def _fit(draw: Any, text: str, font: Any, width: float) -> str:
    """``text``, cut to ``width`` pixels with an ellipsis where it does not fit."""
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text.rstrip() + "…"


def overlay_layout(size: tuple[int, int], lines: list[str]) -> tuple[int, list[str]]:
    """The font size and the lines as drawn on a frame of ``size`` (width, height): the height's 1/15, at
    least :data:`MIN_TEXT_PX`, smaller only as far as that floor to fit the widest line; what still does not fit
    is cut with an ellipsis, never past the frame's edge."""
    from PIL import Image, ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    room = size[0] - 2 * OVERLAY_PAD
    px = max(MIN_TEXT_PX, size[1] // 15)
    while px > MIN_TEXT_PX and max(draw.textlength(t, font=_font(px)) for t in lines) > room:
        px -= 1
    return px, [_fit(draw, t, _font(px), room) for t in lines]


OVERLAY_PAD = 4


def _overlay(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """``frame`` with ``lines`` of text in its top-left corner, white on a translucent dark box
    (:func:`overlay_layout`)."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame).convert("RGBA")
    layer = Image.new("RGBA", img.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    px, lines = overlay_layout(img.size, lines)
    font = _font(px)
    pad, step = OVERLAY_PAD, px + 2
    width = max(draw.textlength(t, font=font) for t in lines) + 2 * pad
    draw.rectangle([0, 0, width, pad * 2 + step * len(lines)], fill=(0, 0, 0, 150))
    for i, t in enumerate(lines):
        draw.text((pad, pad + i * step), t, fill=(255, 255, 255, 255), font=font)
    return np.asarray(Image.alpha_composite(img, layer).convert("RGB"))


def overlay_lines(method: str, task: str, episode: int, episodes: int, first_episode: int, t: int, ret: float,
                  measure: str) -> list[str]:
    """The overlay's text: who acts where, which episode and step, how it does (short lines: a clip is small)."""
    ep = f"{episode + 1}/{episodes}" if first_episode == 0 else f"{episode + 1} ({episode - first_episode + 1}/" \
        f"{episodes})"
    name = task.split("/")[-1].removesuffix("-v0")
    return [f"{method} on {name}", f"episode {ep}  step {t}", f"return {ret:.0f}  {measure}"]


def _few_colors(frame: np.ndarray) -> np.ndarray:
    """``frame`` in :data:`GIF_COLORS` colors (Pillow's GIF writer then keeps them exactly)."""
    from PIL import Image

    img = Image.fromarray(frame).quantize(GIF_COLORS, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    return np.asarray(img.convert("RGB"))


def _measure(info: dict[str, Any], family: str) -> str:
    if family == "ant":
        return f"goals {int(info.get('goals_reached', 0))}"
    return f"{float(info.get('x_position', 0.0)):.1f} m, obstacles {int(info.get('obstacles_passed', 0))}"


def check_writer_installed() -> None:
    """Raise a :class:`ConfigError` naming the fix when imageio (the ``video`` extra) is not installed."""
    import importlib.util

    if importlib.util.find_spec("imageio") is None:
        raise ConfigError("writing videos needs imageio, which is not installed: pip install 'hatrl[video]'")


def _writer(path: Path, fps: int) -> Any:
    import imageio.v2 as imageio

    if path.suffix == ".gif":
        return imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    try:
        return imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=8)
    except (ImportError, RuntimeError, ValueError) as e:  # no ffmpeg plugin
        raise ConfigError(f"writing MP4 needs imageio's ffmpeg plugin ({e}): pip install imageio-ffmpeg, or "
                          "name the video .gif") from e


TMP_PREFIX = ".tmp-"
"""The start of a video's name while it is written (``.tmp-<pid>-<name>``); ``hatrl export`` leaves such files
out."""


def video_tmp_path(path: Path) -> Path:
    """Where the video for ``path`` is written before it is renamed to ``path`` (same directory, same suffix: the
    writer picks the format by it)."""
    return path.with_name(f"{TMP_PREFIX}{os.getpid()}-{path.name}")


def remove_stale_tmp(path: Path) -> None:
    """Remove the temporary files for ``path`` that killed renderings left (their process is gone)."""
    for f in path.parent.glob(f"{TMP_PREFIX}*-{path.name}"):
        pid = f.name[len(TMP_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not Path(f"/proc/{pid}").exists() \
                and sys.platform.startswith("linux"):
            f.unlink(missing_ok=True)


def record_video(run_dir: str | Path, path: str | Path, *, episodes: int = 1, max_steps: int | None = None,
                 fps: int | None = None, width: int = 480, height: int = 360, seed: int = 0,
                 deterministic: bool = True, shadows: bool = False, max_fps: float | None = None,
                 first_episode: int = 0) -> dict[str, Any]:
    """Render ``episodes`` episodes (each cut at ``max_steps`` steps if given) of the policy of ``run_dir`` into
    ``path`` (``.mp4`` or ``.gif``); returns ``{"path", "frames", "fps", "width", "height", "episodes",
    "first_episode", "every"}``.

    ``fps`` defaults to the task's real-time rate (1/dt: 20 for the ant and the cheetah, 125 for the walker),
    capped at 50 for GIFs (browsers slow down faster GIFs). ``max_fps``: where the real-time rate is higher,
    only every ``every``-th step is drawn (the smallest ``every`` that brings the rate to ``max_fps`` or below),
    and ``fps`` defaults to the rate that still plays in real time: a lighter file, rendered faster. The
    episodes are those of ``hatrl evaluate`` with the same ``seed``, from its ``first_episode``-th (0-based; the
    ones before run whole and unrendered, so the video shows e.g. the median episode of an evaluation).
    ``shadows`` False (default) turns MuJoCo's shadows and reflections off: software rendering (Mesa's llvmpipe,
    what ``MUJOCO_GL=egl`` gives on a machine without a GPU) is then about 6x faster per frame, and the robot is
    as easy to see. Raises
    :class:`RenderError` with a clear message when MuJoCo cannot render."""
    path = Path(path)
    if path.suffix not in FORMATS:
        raise ConfigError(f"--video {path}: name the file .mp4 or .gif")
    if episodes < 1 or (max_steps is not None and max_steps < 1) or width < 16 or height < 16 or first_episode < 0:
        raise ConfigError("video episodes and steps must be >= 1, the first episode's index >= 0, width and "
                          "height >= 16 pixels")
    if fps is not None and fps < 1:
        raise ConfigError(f"--fps {fps}: give a frame rate of 1 or more (default: real time)")
    check_writer_installed()
    os.environ.setdefault("MUJOCO_GL", "egl")  # read when mujoco is first imported: the CLI sets it earlier

    from hatrl.agent import load_agent
    from hatrl.envs import TASKS
    from hatrl.evaluation import run_episodes
    from hatrl.runs import load_checkpoint, read_config
    from hatrl.vec import make_vector_env

    cfg = read_config(run_dir)
    ckpt = load_checkpoint(run_dir)
    family = next((t.family for t in TASKS.values() if t.id == cfg.task), "")
    env_kwargs = {**cfg.env_kwargs, "render_mode": "rgb_array", "width": width, "height": height}
    envs = make_vector_env(cfg.task, 1, "sync", env_kwargs)
    env = envs.envs[0]
    u = env.unwrapped
    every = max(1, math.ceil(1.0 / u.dt / max_fps - 1e-9)) if max_fps else 1
    fps = fps or int(round(1.0 / u.dt / every))
    if path.suffix == ".gif":
        fps = min(fps, 50)
    frames = 0
    writer = None

    def frame(episode: int, t: int, ret: float, info: dict[str, Any], end: bool) -> None:
        nonlocal writer, frames
        if end or t % every or episode < first_episode:  # end: the env has reset already, the next frame is
            return  # the next episode's first
        try:
            image = _render(env, u, family, first=frames == 0, shadows=shadows)
        except Exception as e:  # GL context errors come as several types (mujoco.FatalError, ...)
            cause = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            _drop_quietly(e)
            raise RenderError(f"MuJoCo could not render ({cause}). On a machine without a display set "
                              "MUJOCO_GL=egl (headless Mesa EGL; MUJOCO_GL=osmesa where OSMesa is installed)"
                              ) from None
        if writer is None:
            writer = _writer(tmp, fps)
        image = _overlay(image, overlay_lines(cfg.method, cfg.task, episode, episodes, first_episode, t, ret,
                                              _measure(info, family)))
        writer.append_data(_few_colors(image) if path.suffix == ".gif" else image)
        frames += 1

    # written under a temporary name beside ``path`` and renamed over it when complete: a kill mid-render (even
    # SIGKILL) leaves no truncated video under the final name, and an interrupted rendering keeps the file that
    # was there
    tmp = video_tmp_path(path)
    try:
        agent = load_agent(run_dir, envs, cfg=replace(cfg, env_kwargs=env_kwargs), checkpoint=ckpt)
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_tmp(path)
        run_episodes(agent, envs, first_episode + episodes, seed, deterministic, max_steps=max_steps,
                     on_step=frame, cut_from=first_episode)
        if writer is not None:
            writer.close()
            writer = None
            os.replace(tmp, path)
    except BaseException:
        if writer is not None:
            writer.close()
        tmp.unlink(missing_ok=True)  # no half-written video left behind, and the old one kept
        raise
    finally:
        envs.close()
    return {"path": str(path), "frames": frames, "fps": fps, "width": width, "height": height,
            "episodes": episodes, "first_episode": first_episode, "every": every}


def _drop_quietly(e: BaseException) -> None:
    """Free what a failed GL context creation left half-built (held by ``e``'s traceback) now, without the
    "Exception ignored in __del__" tracebacks its destructors would print at exit: one clear error line only."""
    import gc

    hook = sys.unraisablehook
    sys.unraisablehook = lambda _: None
    try:
        e.__traceback__ = None  # the last reference to the half-built objects, mostly: freed right here
        gc.collect()
    finally:
        sys.unraisablehook = hook


def _render(env: Any, u: Any, family: str, *, first: bool, shadows: bool) -> np.ndarray:
    """One frame, the camera aimed at the robot: on the first, the renderer's shadows and reflections set; on the
    ant, the goal arc drawn (markers last one frame)."""
    import mujoco

    from hatrl.envs.catalog import arc_points

    renderer = u.mujoco_renderer
    viewer = renderer._get_viewer("rgb_array")
    if first and not shadows:
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    # follow the robot: Gymnasium's offscreen viewer turns a tracking camera into a free one at every render
    # (camera_id -1), so the free camera is re-aimed at the tracked body before each frame instead
    viewer.cam.lookat[:] = u.data.xpos[int(renderer.default_cam_config.get("trackbodyid", 1))]
    if family == "ant":
        for p in arc_points(u):
            viewer.add_marker(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=p, size=np.full(3, 0.07),
                              rgba=np.array([1.0, 0.55, 0.55, 0.8]))
    return np.asarray(env.render(), dtype=np.uint8)
