"""Drawing of an episode frame (matplotlib, imported lazily) and GIF/MP4 recording.

The frame is drawn by blitting: what stays the same during an episode (axes, goals, points of
interest) is rendered once into a background; each frame restores it and draws only the moving
artists (updated in place with ``set_data``/``set_xy``/``set_center``) with Agg.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIDEO_HINT = ("writing MP4 needs an ffmpeg backend for imageio: install the video extra, "
              "`pip install 'marine-shield[video]'` (imageio[ffmpeg])")
_HULL = np.array([[0.6, 0.0], [-0.4, 0.3], [-0.4, -0.3]])  # vehicle outline in the body frame (m)
_GRID_POINTS = 7  # current arrows per side of the arena


class Renderer:
    """Vehicles with headings, view sectors, goals, points of interest with their keep-off discs,
    safety circles, current.

    ``draw(states, t)`` returns the frame (H, W, 3) uint8; ``reset(scenario, current)`` starts a
    new episode (new geometry, no trails). ``human`` shows the frames in a pyplot window.
    """

    def __init__(self, scenario, current, human: bool = False, size_px: int = 600) -> None:
        from matplotlib.figure import Figure

        self.human = human
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(size_px / 100, size_px / 100), dpi=100)
            plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self.fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
            FigureCanvasAgg(self.fig)
        self.canvas = self.fig.canvas
        self.ax = self.fig.add_subplot()
        self._background = None
        self.canvas.mpl_connect("draw_event", self._capture_background)
        self._build(scenario, current)

    # -- artists ------------------------------------------------------------------------------
    def _build(self, scenario, current) -> None:
        """Create every artist once; the moving ones are marked animated (left out of the
        background) and updated in place by ``draw``."""
        from matplotlib import colormaps
        from matplotlib.patches import Circle, Polygon

        ax, n = self.ax, scenario.n_agents
        ax.clear()
        self.scenario, self.current = scenario, current
        half = scenario.arena
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        colors = colormaps["tab10"](np.arange(n) % 10)
        goal_radius = np.sqrt(2 * scenario.goal_level)
        for i in range(n):
            ax.add_patch(Circle(scenario.goals[i], goal_radius, color=colors[i], alpha=0.4))
            ax.plot(*scenario.poi[i], "s", color=colors[i], ms=6)
            if scenario.keep_off > 0:  # the keep-off disc h_c <= 0 around the point of interest
                ax.add_patch(Circle(scenario.poi[i], scenario.keep_off, fill=False, ls=":",
                                    color=colors[i], lw=1.0))
        grid = np.linspace(-half * 0.9, half * 0.9, _GRID_POINTS)
        gx, gy = np.meshgrid(grid, grid)
        self._grid = np.zeros((gx.size, 6))
        self._grid[:, 0], self._grid[:, 1] = gx.ravel(), gy.ravel()
        self.field = None
        if current.model != "adversarial":  # the adversarial current has no field to show
            self.field = ax.quiver(gx.ravel(), gy.ravel(), np.zeros(gx.size), np.zeros(gx.size),
                                   color="0.75", scale=8, width=0.003, animated=True)
        self.trails = [ax.plot([], [], color=c, lw=1, animated=True)[0] for c in colors]
        self._trail_xy, self._trail_len = np.empty((n, 256, 2)), 0
        angles = np.linspace(-scenario.fov_half_angle, scenario.fov_half_angle, 33)
        self._sector = np.vstack([[0.0, 0.0], scenario.fov_radius
                                  * np.column_stack([np.cos(angles), np.sin(angles)])])
        self.sectors = [ax.add_patch(Polygon(self._sector, color=c, alpha=0.05, animated=True))
                        for c in colors]
        self.circles = [ax.add_patch(Circle((0, 0), scenario.safety_distance / 2, fill=False,
                                            ec=c, ls="--", animated=True)) for c in colors]
        self.hulls = [ax.add_patch(Polygon(_HULL, color=c, animated=True)) for c in colors]
        self.here = ax.quiver(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                              color="tab:blue", scale=8, width=0.004, animated=True)
        self.title = ax.set_title("t = ", animated=True)
        self._moving = [*([self.field] if self.field is not None else []), *self.trails,
                        *self.sectors, *self.circles, *self.hulls, self.here, self.title]
        self._background = None

    def reset(self, scenario, current) -> None:
        """A new episode: new geometry and current, no trails."""
        self._build(scenario, current)

    def _capture_background(self, _event) -> None:
        self._background = self.canvas.copy_from_bbox(self.fig.bbox)

    # -- one frame ----------------------------------------------------------------------------
    def draw(self, states: np.ndarray, t: float) -> np.ndarray:
        """The frame of the true ``states`` (N, 6) at time ``t``."""
        if self.field is not None:
            w = self.current(t, self._grid)
            self.field.set_UVC(w[:, 0], w[:, 1])
        if self._trail_len == self._trail_xy.shape[1]:  # grow the trail buffer
            self._trail_xy = np.concatenate([self._trail_xy, np.empty_like(self._trail_xy)], 1)
        self._trail_xy[:, self._trail_len] = states[:, :2]
        self._trail_len += 1
        trail = self._trail_xy[:, :self._trail_len]
        for i, (x, y, psi) in enumerate(states[:, :3].tolist()):
            self.trails[i].set_data(trail[i, :, 0], trail[i, :, 1])
            c, s = np.cos(psi), np.sin(psi)
            rotation = np.array([[c, s], [-s, c]])  # body -> world, for row vectors
            self.sectors[i].set_xy(self._sector @ rotation + (x, y))
            self.circles[i].set_center((x, y))
            self.hulls[i].set_xy(_HULL @ rotation + (x, y))
        w_here = self.current(t, states)
        self.here.set_offsets(states[:, :2])
        self.here.set_UVC(w_here[:, 0], w_here[:, 1])
        self.title.set_text(f"t = {t:5.2f} s")
        if self._background is None:
            self.canvas.draw()  # the static layer, captured by _capture_background
        self.canvas.restore_region(self._background)
        for artist in self._moving:
            self.ax.draw_artist(artist)
        frame = _rgb(np.asarray(self.canvas.buffer_rgba()))
        if self.human:
            self.canvas.blit(self.fig.bbox)
            self.canvas.flush_events()
        return frame

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)


def _rgb(rgba: np.ndarray) -> np.ndarray:
    """The RGB channels as a new contiguous array (channel by channel: 4x faster than
    ``rgba[..., :3].copy()``, whose innermost run is 3 bytes)."""
    out = np.empty(rgba.shape[:2] + (3,), dtype=np.uint8)
    for channel in range(3):
        out[..., channel] = rgba[..., channel]
    return out


def _video_target(path: str | Path, fps) -> Path:
    """Check a video's path and frame rate, and that its writer is installed, before any work."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"video path {str(path)!r} has suffix {suffix!r}; expected '.gif' or "
                         "'.mp4'")
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or fps < 1:
        raise ValueError(f"video fps={fps!r}: expected an int >= 1")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401  (the backend imageio uses for MP4)
        except ImportError as err:
            raise ImportError(f"{VIDEO_HINT} ({err})") from err
    return path


def save_video(frames, path: str | Path, fps: int = 20) -> Path:
    """Write frames (list of HxWx3 uint8) to a GIF (imageio's pillow plugin) or an MP4
    (imageio's ffmpeg plugin, the ``video`` extra), by the suffix of ``path``."""
    import imageio.v2 as imageio

    path = _video_target(path, fps)
    frames = list(frames)
    if not frames:
        raise ValueError("save_video: no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=int(fps), macro_block_size=2)
    return path


def record_episode(env, policy, path: str | Path, seed: int | None = None, every: int = 2,
                   fps: int = 10) -> Path:
    """Run one episode of a parallel env (``render_mode='rgb_array'``) under ``policy`` (an
    ``agents`` policy with ``predict(observations, env)``, or such a callable) and write every
    ``every``-th frame to ``path`` (``.gif``, or ``.mp4`` with the ``video`` extra)."""
    mode = getattr(env, "render_mode", None)
    if mode != "rgb_array":
        raise ValueError(f"record_episode needs an env made with render_mode='rgb_array' (got "
                         f"render_mode={mode!r}): e.g. marine_env.parallel_env("
                         "render_mode='rgb_array', ...)")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"record_episode: every={every!r}, expected an int >= 1")
    _video_target(path, fps)
    act = policy.predict if hasattr(policy, "predict") else policy
    observations, _ = env.reset(seed=seed)
    frames, step = [env.render()], 0
    while env.agents:
        observations, *_ = env.step(act(observations, env))
        step += 1
        if step % every == 0:
            frames.append(env.render())
    return save_video(frames, path, fps=fps)
