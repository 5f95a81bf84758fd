"""The ceiling map of a self-survey, as a PNG: what a person checks before trusting the room file.

Each luminaire with its sigma ellipse in x, y (drawn enlarged, the factor in the legend) and its
height's sigma in the label; each frame's floor position with its heading (the camera's x axis)
and a faint line to each luminaire it linked; where a previous room file is given, an arrow from
its position of each luminaire to the new one, with the distance. matplotlib is optional (the
project's dev extra); without it a clear error says how to get it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.errors import ConfigError

ELLIPSE_SCALE = 50.0       # sigma ellipses are millimetres on a map of metres: drawn this much larger


def require_matplotlib():
    try:
        import matplotlib
    except ImportError:
        raise ConfigError("the ceiling map needs matplotlib: pip install matplotlib "
                          "(or install the project's dev extra), or leave out --map") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def draw_ceiling_map(result, path: str | Path, previous=None, title: str = "") -> None:
    """Write the map of `result` (rig.calib.selfsurvey.SelfSurvey) to `path`; `previous`: a Room
    in the same frame, whose luminaires are drawn moved to the new positions."""
    from matplotlib.patches import Ellipse

    plt = require_matplotlib()
    fig, ax = plt.subplots(figsize=(8, 6.5), dpi=100)
    positions = {led.id: led.position_m for led in result.leds}
    for frame in result.used_frames:
        for led_id in frame.leds:
            ax.plot(*zip(frame.position_m[:2], positions[led_id][:2]), color="0.85", lw=0.5, zorder=1)
    for frame in result.used_frames:
        x, y = frame.position_m[:2]
        d = 0.12 * np.array([np.cos(np.radians(frame.heading_deg)), np.sin(np.radians(frame.heading_deg))])
        ax.plot(x, y, "o", color="tab:blue", ms=3, zorder=2)
        ax.arrow(x, y, *d, color="tab:blue", width=0.004, head_width=0.04, length_includes_head=True, zorder=2)
    for led, i in zip(result.leds, range(len(result.leds))):
        cov = result.covariance[3 * i:3 * i + 2, 3 * i:3 * i + 2]
        values, vectors = np.linalg.eigh(cov)
        width, height = 2 * ELLIPSE_SCALE * np.sqrt(np.maximum(values, 0))
        angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
        ax.add_patch(Ellipse(led.position_m[:2], width, height, angle=angle, fc="gold", ec="darkorange", zorder=3))
        ax.plot(*led.position_m[:2], "k+", ms=6, zorder=4)
        ax.annotate(f"{led.id}\nz {led.position_m[2]:.3f} ±{1000 * led.sigma_m[2]:.1f} mm", led.position_m[:2],
                    textcoords="offset points", xytext=(6, 6), fontsize=7, zorder=5)
    if previous is not None:
        _draw_moves(ax, previous, positions)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"self-survey: {len(result.leds)} luminaires, {len(result.used_frames)} frames, "
                          f"RMS {result.rms_px:.2f} px", fontsize=10)
    ax.plot([], [], "o", color="tab:blue", ms=3, label="frame (heading: camera x)")
    ax.add_patch(Ellipse((np.nan, np.nan), 0, 0, fc="gold", ec="darkorange", label=f"1σ in x, y (×{ELLIPSE_SCALE:g})"))
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _draw_moves(ax, previous, positions: dict) -> None:
    for led in previous.leds:
        if led.id not in positions:
            continue
        old, new = np.asarray(led.position_m[:2]), positions[led.id][:2]
        ax.annotate("", new, old, arrowprops={"arrowstyle": "->", "color": "crimson", "lw": 1.0}, zorder=4)
        ax.annotate(f"{100 * np.linalg.norm(new - old):.1f} cm", old, textcoords="offset points", xytext=(-10, -12),
                    fontsize=6, color="crimson", zorder=5)
    ax.plot([], [], color="crimson", lw=1, label="moved from the previous room file")
