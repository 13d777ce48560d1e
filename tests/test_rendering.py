"""Render modes of every environment (envs/checks.py's render_mode_arg, WipingEnv.render_frame):
RGB and depth frames headless (MUJOCO_GL=egl), "human" refused in one line without a display,
and Gymnasium's RecordVideo writing a file from the [rl] extra."""

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest

import tmskills  # noqa: F401  (registers the environments)

IDS = ["tmskills/Wiping-v0", "tmskills/WipeDirt-v1", "tmskills/TankSchedule-v1"]
SMALL = {"tmskills/TankSchedule-v1": {"n_skills": 2}}


def _make(env_id, **kw):
    return gym.make(env_id, width=64, height=48, **SMALL.get(env_id, {}), **kw)


@pytest.mark.parametrize("env_id", IDS)
def test_depth_array_renders_metres_per_pixel(env_id):
    env = _make(env_id, render_mode="depth_array")
    env.reset(seed=0)
    depth = env.render()
    assert depth.shape == (48, 64) and depth.dtype == np.float32
    # The side camera looks at the cell from about a metre: every pixel a few dm to a few m.
    assert np.all(np.isfinite(depth)) and 0.05 < float(np.median(depth)) < 10.0
    env.close()


@pytest.mark.skipif(
    bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")),
    reason="a display exists: 'human' opens a window there",
)
@pytest.mark.parametrize("env_id", IDS)
def test_human_is_refused_at_construction_without_a_display(env_id):
    """Made directly (gym.make hands an unlisted "human" to Gymnasium's HumanRendering)."""
    env_class = gym.spec(env_id).entry_point
    module, name = env_class.split(":")
    cls = getattr(__import__(module, fromlist=[name]), name)
    assert "human" not in cls.metadata["render_modes"]  # check_env renders every listed mode
    with pytest.raises(ValueError, match="needs a display.*RecordVideo"):
        cls(render_mode="human", **SMALL.get(env_id, {}))


def test_an_unknown_render_mode_is_refused_naming_the_modes():
    with pytest.raises(ValueError, match="render_mode must be None or one of 'rgb_array', 'depth_array'"):
        _make("tmskills/WipeDirt-v1", render_mode="rgb")


def test_record_video_writes_a_file(tmp_path):
    pytest.importorskip("moviepy", reason="RecordVideo needs moviepy (the [rl] extra)")
    env = gym.wrappers.RecordVideo(
        _make("tmskills/WipeDirt-v1", render_mode="rgb_array", max_episode_steps=5), str(tmp_path), disable_logger=True
    )
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(5):
            *_, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
            if terminated or truncated:
                break
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
