"""Rendering and video recording: frames, blitting, resets, GIF/MP4 and their errors."""

from __future__ import annotations

import numpy as np
import pytest

import marine_env


def _zero_actions(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


def test_render_rgb_array_and_record_gif(tmp_path):
    import imageio.v2 as imageio

    from marine_env.render import record_episode

    env = marine_env.parallel_env(render_mode="rgb_array", current="field", gamma=0.5,
                                  max_time=1.0)
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 10 and frame.shape[1] > 10
    assert frame.min() < frame.max()  # something is drawn
    path = record_episode(env, lambda obs, e: {a: np.array([1.0, 0.2]) for a in e.agents},
                          tmp_path / "episode.gif", seed=0, every=5)
    assert path.exists() and path.stat().st_size > 0
    frames = imageio.mimread(path)
    assert len(frames) == 1 + round(1.0 / env.dt) // 5
    env.close()


def test_render_without_mode_returns_none():
    env = marine_env.parallel_env(max_time=1.0)
    assert env.render_mode is None
    env.reset(seed=0)
    with pytest.warns(UserWarning):
        assert env.render() is None


# BUG (marine_env/env.py reset(), line 147; marine_env/render.py Renderer.trails, lines 22 and
# 46): reset() keeps the Renderer, whose per-agent trails are only ever appended to, so every
# frame of a new episode also draws the previous episode's trails (record_episode twice on one
# env records the first episode's paths into the second GIF). Expected: the first frame after
# reset(seed=s) is the same as on a fresh env (env.close() then reset() does give it).
def test_render_after_reset_forgets_previous_episode():
    def fresh_frame():
        env = marine_env.parallel_env(render_mode="rgb_array", max_time=1.0)
        env.reset(seed=0)
        frame = env.render()
        env.close()
        return frame

    reference = fresh_frame()
    assert np.array_equal(reference, fresh_frame())  # rendering itself is deterministic
    env = marine_env.parallel_env(render_mode="rgb_array", max_time=1.0)
    env.reset(seed=0)
    env.render()
    for _ in range(5):
        env.step({a: np.array([1.0, 0.5]) for a in env.agents})
        env.render()
    env.reset(seed=0)
    frame = env.render()
    env.close()
    differing = int(np.any(frame != reference, axis=2).sum())
    assert differing == 0, (f"BUG: first frame after reset differs from a fresh env's in "
                            f"{differing} pixels (previous episode's trails still drawn)")


def test_record_episode_needs_rgb_array_and_names_the_video_extra(tmp_path, monkeypatch):
    import sys

    from marine_env.render import record_episode, save_video

    def policy(obs, env):
        return _zero_actions(env)

    for mode in (None, "human"):
        env = marine_env.parallel_env(max_time=0.5)
        env.render_mode = mode  # (a human window is never opened: the check comes first)
        with pytest.raises(ValueError, match="render_mode='rgb_array'"):
            record_episode(env, policy, tmp_path / "episode.gif")
    env = marine_env.parallel_env(render_mode="rgb_array", max_time=0.5)
    with pytest.raises(ValueError, match="suffix"):
        record_episode(env, policy, tmp_path / "episode.avi")
    with pytest.raises(ValueError, match="no frames"):
        save_video([], tmp_path / "empty.gif")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if the extra were missing
    with pytest.raises(ImportError, match=r"marine-shield\[video\]"):
        record_episode(env, policy, tmp_path / "episode.mp4")
    assert not (tmp_path / "episode.mp4").exists()


def test_record_mp4_with_the_video_extra_or_a_clear_error(tmp_path):
    """With imageio-ffmpeg (the video extra) the MP4 is written and read back frame by frame;
    without it the error names the extra."""
    import importlib.util

    from marine_env.render import record_episode

    env = marine_env.parallel_env(render_mode="rgb_array", max_time=1.0)
    path = tmp_path / "episode.mp4"
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(ImportError, match="video"):
            record_episode(env, lambda obs, e: _zero_actions(e), path)
        return
    import imageio.v2 as imageio

    record_episode(env, lambda obs, e: {a: np.array([1.0, 0.3]) for a in e.agents}, path,
                   seed=0, every=4, fps=10)
    with imageio.get_reader(path) as reader:
        frames = [frame for frame in reader]  # (list() asks the stream's length: inf)
        assert reader.get_meta_data()["fps"] == 10
    assert len(frames) == 1 + round(1.0 / env.dt) // 4
    assert frames[0].shape == (600, 600, 3)
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).max() > 50  # they moved


def test_frames_follow_the_vessels():
    """Blitting redraws the moving artists each frame: frames differ where vessels move, the
    static layer (goal discs) stays, and the same state gives the same frame."""
    env = marine_env.parallel_env(render_mode="rgb_array", max_time=2.0)
    env.reset(seed=0)
    first = env.render()
    assert np.array_equal(first, env.render())
    for _ in range(10):
        env.step({a: np.array([1.0, 0.0]) for a in env.agents})
    moved = env.render()
    assert np.any(moved != first, axis=2).sum() > 200
    ax, height = env._renderer.ax, moved.shape[0]
    for goal in env.scenario.goals:
        col, row = ax.transData.transform(goal)
        pixel = (int(height - row), int(col))
        assert np.array_equal(moved[pixel], first[pixel])
        assert not np.array_equal(moved[pixel], [255, 255, 255])  # the disc is drawn there
    env.close()
