"""``uas-sep render``: an animation of one episode under a policy and a stage stack.

Each frame shows the truth (aircraft and headings on the route map), what the policy saw
(for every aircraft, the position its observation gives each intruder in view: a ghost mark
at ``own position + observed relative position``, so the adversary's inflated separations are
visible), the filter's worst-case uncertainty boxes ``+- R_max kappa_p`` around those
ghosts (observation and action filters), aircraft whose command an action filter overrode
(orange), and NMACs (red discs, kept on screen for a few seconds). Frames are written as a GIF
(Pillow, which Matplotlib already needs) and, where an ``ffmpeg`` binary is installed, an MP4.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import Compose, TransformedEnv

from uas_sep_env.constants import NMAC_DISTANCE_M
from uas_sep_env.keys import NMAC_KEY, OBSERVATION_KEY, report_key

__all__ = ["Frame", "record_episode", "write_animation"]

_NMAC_PERSIST_S = 8.0
_GHOST_RANGE_M = 450.0  # ghosts of intruders nearer than this (m) are drawn: the encounters that matter


@dataclass
class Frame:
    """One drawn instant.

    Attributes:
        time_s: Episode time.
        position_m: ``(A, 2)`` true positions of the flying aircraft.
        heading_rad: ``(A,)`` their headings.
        ghosts_m: ``(G, 2)`` observed positions of intruders (own true position + observed
            relative position), for intruders observed within ``_GHOST_RANGE_M``.
        overridden: ``(A,)`` bool, an action filter changed this aircraft's command.
        nmac_m: ``(P, 2)`` positions of recent NMACs.
        nmac_count: NMACs so far.
    """

    time_s: float
    position_m: np.ndarray
    heading_rad: np.ndarray
    ghosts_m: np.ndarray
    overridden: np.ndarray
    nmac_m: np.ndarray
    nmac_count: int
    extras: dict[str, Any] = field(default_factory=dict)


def record_episode(policy: Any, stack: Any, seed: int = 0, scenario: Any = None, every_s: int = 5,
                   max_steps: int | None = None) -> tuple[list[Frame], Any]:
    """Fly one seeded episode (a batch of one) and keep a :class:`Frame` every ``every_s`` s.

    Args:
        policy: Callable on TensorDicts writing ``("agents", "action")``.
        stack: A :class:`~uas_sep_env.stages.stack.StageStack`.
        seed: The traffic seed.
        scenario: Scenario (default: the default scenario).
        every_s: Seconds between frames.
        max_steps: Stop after this many steps (default: the episode's end).

    Returns:
        ``(frames, the episode's EpisodeRecord)``.
    """
    from uas_sep_env.adapters.envs.torchrl_env import UASSepTorchEnv
    from uas_sep_env.apps.evaluation.runner import action_report_keys, run_episodes

    base = UASSepTorchEnv(num_envs=1, scenario=scenario, validate_actions=False)
    transforms = [factory() for factory in stack.transforms()]
    env = TransformedEnv(base, Compose(*transforms)) if transforms else base
    layout = base.layout
    keys = action_report_keys(env)
    frames: list[Frame] = []
    recent: list[tuple[float, np.ndarray]] = []
    steps = {"n": 0}

    class Stop(Exception):
        pass

    def observe(td: Any, running: torch.Tensor) -> None:
        a = base.airspace
        t = float(a.time_s[0])
        nmac = td.get(("next", *NMAC_KEY))[0].squeeze(-1)
        if bool(nmac.any()):
            recent.append((t, a.position_m[0][nmac].cpu().numpy()))
        steps["n"] += 1
        if max_steps is not None and steps["n"] >= max_steps:
            raise Stop
        if steps["n"] % every_s:
            return
        active = a.active[0].cpu().numpy()
        pos = a.position_m[0].cpu().numpy()
        rows = td.get(("next", *OBSERVATION_KEY))[0].cpu().numpy()  # what the policy sees next
        _, slots = layout.split(rows)
        rel = slots[..., [layout.intruder_index("rel_east"), layout.intruder_index("rel_north")]]
        valid = slots[..., layout.intruder_index("valid")] == 1
        near = valid & (np.hypot(rel[..., 0], rel[..., 1]) < _GHOST_RANGE_M)
        ghosts = (pos[:, None, :] + rel)[near & active[:, None]]
        over = np.zeros(len(active), dtype=bool)
        for key in keys:
            over |= td.get(("next", *report_key(key, "overridden")))[0].squeeze(-1).cpu().numpy()
        kept = [(s, p) for s, p in recent if t - s <= _NMAC_PERSIST_S]
        recent[:] = kept
        frames.append(Frame(t, pos[active], a.heading_rad[0].cpu().numpy()[active], ghosts, over[active],
                            np.concatenate([p for _, p in kept]) if kept else np.zeros((0, 2)),
                            int(a.safety.nmac_count[0])))

    record = None
    with torch.inference_mode():
        try:
            records, _ = run_episodes(env, base, policy, [seed], observe=observe)
            record = records[0]
        except Stop:
            pass
    return frames, record


def _draw(ax: Any, frame: Frame, scenario: Any, box_m: float, title: str,
          window: tuple[float, float, float] | None = None) -> None:
    from matplotlib.patches import Circle, Rectangle

    ax.clear()
    for route in scenario.routes:
        pts = np.asarray(route.waypoints)
        ax.plot(pts[:, 0], pts[:, 1], color="0.8", lw=1.2, zorder=1)
    if box_m > 0:
        for g in frame.ghosts_m:
            ax.add_patch(Rectangle(g - box_m, 2 * box_m, 2 * box_m, fill=False, lw=0.5, color="tab:purple",
                                   alpha=0.5, zorder=2))
    if len(frame.ghosts_m):
        ax.scatter(frame.ghosts_m[:, 0], frame.ghosts_m[:, 1], marker="x", s=22, color="tab:olive", lw=1.0,
                   zorder=3, label="intruders as observed")
    colours = np.where(frame.overridden, "tab:orange", "tab:blue")
    if len(frame.position_m):
        ax.quiver(frame.position_m[:, 0], frame.position_m[:, 1], np.cos(frame.heading_rad),
                  np.sin(frame.heading_rad), color=colours, scale=45, width=0.004, zorder=4)
    for p in frame.nmac_m:
        ax.add_patch(Circle(p, 2.5 * NMAC_DISTANCE_M, color="tab:red", alpha=0.45, zorder=5))
    ax.set_title(f"{title}\nt = {frame.time_s:.0f} s   flying {len(frame.position_m)}   NMACs {frame.nmac_count}",
                 fontsize=9)
    ax.set_aspect("equal")
    if window is not None:
        east, north, half = window[0], window[1], window[2] / 2
        ax.set_xlim(east - half, east + half)
        ax.set_ylim(north - half, north + half)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    handles = [ax.scatter([], [], marker=">", color="tab:blue", label="aircraft (truth)"),
               ax.scatter([], [], marker=">", color="tab:orange", label="command overridden by the filter"),
               ax.scatter([], [], marker="x", color="tab:olive", label="intruders as the policy saw them"),
               ax.scatter([], [], marker="o", color="tab:red", alpha=0.45, label="NMAC")]
    if box_m > 0:
        handles.append(ax.scatter([], [], marker="s", facecolors="none", edgecolors="tab:purple",
                                  label=f"worst-case box +-{box_m:.0f} m"))
    ax.legend(handles=handles, loc="lower left", fontsize=6.5)


def write_animation(frames: list[Frame], scenario: Any, out: str | Path, *, box_m: float = 0.0,
                    title: str = "", fps: int = 8, mp4: bool = True,
                    window: tuple[float, float, float] | None = None, overwrite: bool = True) -> list[Path]:
    """Write the frames as a GIF at ``out`` (and an MP4 beside it when ``ffmpeg`` exists),
    atomically; an existing file is replaced only with ``overwrite`` (else ``FileExistsError``).

    ``window``: ``(east, north, width)`` in m to zoom on (default: the whole map).

    Returns:
        The files written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write (the episode ended before the first frame)")
    from uas_sep_env.files import atomic_output

    out = Path(out)
    fig = Figure(figsize=(7, 7), dpi=72)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    images = []
    for frame in frames:
        _draw(ax, frame, scenario, box_m, title, window)
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    pil = [Image.fromarray(i) for i in images]
    with atomic_output(out, "--out", overwrite) as tmp:
        pil[0].save(tmp, format="GIF", save_all=True, append_images=pil[1:], duration=int(1000 / fps), loop=0,
                    optimize=True)
    written = [out]
    ffmpeg = shutil.which("ffmpeg")
    if mp4 and ffmpeg:
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            for k, image in enumerate(pil):
                image.save(Path(tmp) / f"f{k:05d}.png")
            mp4_path = out.with_suffix(".mp4")
            with atomic_output(mp4_path, "--out (its .mp4)", overwrite) as mp4_tmp:
                subprocess.run([ffmpeg, "-y", "-loglevel", "error", "-framerate", str(fps), "-i",
                                str(Path(tmp) / "f%05d.png"), "-pix_fmt", "yuv420p", "-vf",
                                "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(mp4_tmp)], check=True)
            written.append(mp4_path)
    return written
