"""Drawing of an episode frame (matplotlib, imported lazily) and GIF/MP4 recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class Renderer:
    """Vehicles with headings, view sectors, goals, points of interest, safety circles, current."""

    def __init__(self, scenario, vessel, human: bool = False, size_px: int = 600) -> None:
        import matplotlib

        if not human:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self.plt, self.human = plt, human
        self.fig, self.ax = plt.subplots(figsize=(size_px / 100, size_px / 100), dpi=100)
        self.trails: list[list[np.ndarray]] = [[] for _ in range(scenario.n_agents)]
        if human:
            plt.ion()
            plt.show(block=False)

    def reset(self, scenario) -> None:
        """Forget the trails of the previous episode."""
        self.trails = [[] for _ in range(scenario.n_agents)]

    def draw(self, states, t, current_here, current_fn, scenario) -> np.ndarray:
        from matplotlib.patches import Circle, Polygon, Wedge

        ax, half = self.ax, scenario.arena
        ax.clear()
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:5.2f} s")
        colors = self.plt.cm.tab10(np.arange(scenario.n_agents) % 10)
        grid = np.linspace(-half * 0.9, half * 0.9, 7)
        gx, gy = np.meshgrid(grid, grid)
        pts = np.zeros((gx.size, 6))
        pts[:, 0], pts[:, 1] = gx.ravel(), gy.ravel()
        if current_fn.model != "adversarial":
            w = current_fn(t, pts)
            ax.quiver(pts[:, 0], pts[:, 1], w[:, 0], w[:, 1], color="0.75", scale=8, width=0.003)
        for i, (x, y, psi, *_rest) in enumerate(states):
            c = colors[i]
            self.trails[i].append(np.array([x, y]))
            trail = np.array(self.trails[i])
            ax.plot(trail[:, 0], trail[:, 1], color=c, lw=1)
            deg = np.degrees
            ax.add_patch(Wedge((x, y), scenario.fov_radius, deg(psi - scenario.fov_half_angle),
                               deg(psi + scenario.fov_half_angle), color=c, alpha=0.05))
            ax.add_patch(Circle((x, y), scenario.safety_distance / 2, fill=False, ec=c, ls="--"))
            body = np.array([[0.6, 0.0], [-0.4, 0.3], [-0.4, -0.3]])
            rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
            ax.add_patch(Polygon(body @ rot.T + [x, y], color=c))
            gx_, gy_ = scenario.goals[i]
            ax.add_patch(Circle((gx_, gy_), np.sqrt(2 * scenario.goal_level), color=c, alpha=0.4))
            px, py = scenario.poi[i]
            ax.plot(px, py, "s", color=c, ms=6)
            ax.quiver(x, y, current_here[i, 0], current_here[i, 1], color="tab:blue", scale=8,
                      width=0.004)
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self.plt.pause(0.001)
        return frame

    def close(self) -> None:
        self.plt.close(self.fig)


def save_video(frames, path: str | Path, fps: int = 20) -> Path:
    """Write frames (list of HxWx3 uint8) to a GIF or MP4 (by suffix) with imageio."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, frames, fps=fps)
    return path


def record_episode(env, policy, path: str | Path, seed: int | None = None, every: int = 2,
                   fps: int = 10) -> Path:
    """Run one episode of a parallel env (``render_mode='rgb_array'``) under ``policy`` (an
    ``agents`` policy with ``predict(observations, env)``, or such a callable) and write every
    ``every``-th frame to ``path``."""
    act = policy.predict if hasattr(policy, "predict") else policy
    observations, _ = env.reset(seed=seed)
    frames, step = [env.render()], 0
    while env.agents:
        observations, *_ = env.step(act(observations, env))
        step += 1
        if step % every == 0:
            frames.append(env.render())
    return save_video(frames, path, fps=fps)
