"""A video of the contact-loss case: the high tank and the learned schedule side by side.

Written with whatever is installed: imageio (mp4 needs imageio-ffmpeg), else an ``ffmpeg``
binary, else Pillow for a ``.gif``. Without any, nothing is written and the reason is returned.
Each writes a temporary file that is renamed when complete (:func:`tmskills.io.atomic_write`).
ffmpeg chooses its container by the output name's ending, so the writer is handed a
temporary name that ends in the destination's extension (``.area.mp4.XXXXXXXX.tmp.mp4``),
renamed onto :func:`atomic_write`'s own temporary file once written. A writer that leaves an
empty file has written nothing: that is an error too, never a video.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np

from tmskills.budget import Budget
from tmskills.envs.wiping import ACTION_INJECT, WipingEnv
from tmskills.io import atomic_write
from tmskills.skill import Skill

FPS = 25  # every 4th control step of 10 ms
FFMPEG_FORMATS = {".mkv": "matroska", ".m4v": "mp4"}  # ffmpeg's muxer names that are no extension


def render_rollout(env: WipingEnv, skill: Skill, budget: Budget, every: int = 4) -> list[np.ndarray]:
    """RGB frames of ``skill`` executed with ``budget`` (``env`` has ``render_mode="rgb_array"``)."""
    frames = []
    budget.reset()
    options = {"skill": skill, "tank_energy_j": budget.tank_initial_j}
    if budget.contact_watch is not None:
        options["contact_watch"] = budget.contact_watch
    obs, info = env.reset(options=options)
    frames.append(env.render())
    action = np.zeros(env.action_space.shape)
    for k in range(1, len(skill)):
        action[ACTION_INJECT] = budget.inject_j(k, info)
        obs, _, terminated, truncated, info = env.step(action)
        if k % every == 0:
            frames.append(env.render())
        if terminated or truncated:
            break
    return frames


def side_by_side(*clips: list[np.ndarray]) -> list[np.ndarray]:
    """One clip of frames placed left to right; shorter clips hold their last frame."""
    n = max(len(c) for c in clips)
    return [np.hstack([c[min(i, len(c) - 1)] for c in clips]) for i in range(n)]


def _named(suffix: str, write):
    """``write`` given a temporary path that ends in ``suffix``; the result moved to ``tmp``."""

    def inner(tmp: Path) -> None:
        named = tmp.with_name(tmp.name + suffix)
        try:
            write(named)
            if not named.exists() or named.stat().st_size == 0:
                raise RuntimeError(f"the writer left no {suffix} data")
            os.replace(named, tmp)
        finally:
            named.unlink(missing_ok=True)

    return inner


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = FPS) -> str | None:
    """Write ``frames``; returns None on success, else why nothing was written."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        import imageio.v3 as iio

        atomic_write(path, _named(suffix, lambda tmp: iio.imwrite(tmp, np.stack(frames), extension=suffix, fps=fps)))
        return None
    except OSError:
        raise  # the disk, not the writer: one line naming the path
    except Exception as exc:  # not installed, or no backend for this format
        reason = f"imageio: {exc}"
    if shutil.which("ffmpeg"):
        h, w, _ = frames[0].shape
        cmd = [
            "ffmpeg",
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{w}x{h}",
            "-r",
            str(fps),
            "-i",
            "-",
            "-pix_fmt",
            "yuv420p",
            "-f",
            FFMPEG_FORMATS.get(suffix, suffix.lstrip(".")),
        ]
        atomic_write(
            path,
            _named(
                suffix,
                lambda tmp: subprocess.run([*cmd, str(tmp)], input=b"".join(f.tobytes() for f in frames), check=True),
            ),
        )
        return None
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        atomic_write(
            path,
            _named(
                suffix,
                lambda tmp: images[0].save(
                    tmp, format="GIF", save_all=True, append_images=images[1:], duration=1000 // fps, loop=0
                ),
            ),
        )
        return None
    return f"no video writer for {path.suffix} ({reason}; no ffmpeg on PATH); a .gif path works with Pillow"
