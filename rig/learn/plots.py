"""The thesis's evaluation figures (5.3–5.9) as PNG files, drawn with matplotlib (`plots` extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.errors import ConfigError
from rig.learn.eval_stats import Matched, split_latency


def pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise ConfigError("figures need matplotlib: pip install 'vlp-rig[plots]' (or use --no-plots)") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def estimates_2d(matched: list[Matched], path: Path) -> Path:
    """Figure 5.3: estimates and reference points in the floor plane."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    fixes = [m for m in matched if m.estimate_m is not None]
    if fixes:
        est = np.array([m.estimate_m for m in fixes])
        ax.scatter(est[:, 0], est[:, 1], s=10, c="tab:blue", alpha=0.6, label="estimates", zorder=3)
    ref = np.unique(np.array([m.truth_m for m in matched]).round(4), axis=0)
    ax.scatter(ref[:, 0], ref[:, 1], marker="x", s=60, c="tab:red", label="reference points")
    ax.set_xlabel("X (m)"); ax.set_ylabel("Y (m)"); ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("2D position estimates"); ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def estimates_3d(matched: list[Matched], path: Path) -> Path:
    """Figure 5.4: estimates and reference points in space."""
    plt = pyplot()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    fixes = [m for m in matched if m.estimate_m is not None]
    if fixes:
        est = np.array([m.estimate_m for m in fixes])
        ax.scatter(est[:, 0], est[:, 1], est[:, 2], s=8, c="tab:blue", alpha=0.6, label="estimates")
    ref = np.unique(np.array([m.truth_m for m in matched]).round(4), axis=0)
    ax.scatter(ref[:, 0], ref[:, 1], ref[:, 2], marker="x", s=60, c="tab:red", label="reference points")
    ax.set_xlabel("X (m)"); ax.set_ylabel("Y (m)"); ax.set_zlabel("Z (m)")
    ax.set_title("3D position estimates"); ax.legend()
    return _save(fig, path)


def _point_order(points):
    return sorted(set(points), key=lambda p: (0, int(p)) if p.isdigit() else (1, p))


def error_bars(matched: list[Matched], path: Path) -> Path:
    """Figure 5.5: mean error at each floor point, 3D and 2D."""
    plt = pyplot()
    fixes = [m for m in matched if m.estimate_m is not None]
    points = _point_order([m.point for m in fixes])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, attr, label in ((axes[0], "error_3d", "3D"), (axes[1], "error_2d", "2D")):
        means = [100 * np.mean([getattr(m, attr) for m in fixes if m.point == p]) for p in points]
        ax.bar(range(len(points)), means, color="tab:blue")
        ax.set_xticks(range(len(points)), points)
        ax.set_xlabel("floor point"); ax.set_title(f"mean {label} error per point"); ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("error (cm)")
    return _save(fig, path)


def error_cdf(matched: list[Matched], path: Path) -> Path:
    """Figure 5.6: cumulative distribution of the 3D and 2D errors."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    fixes = [m for m in matched if m.estimate_m is not None]
    for attr, label in (("error_3d", "3D"), ("error_2d", "2D")):
        errors = np.sort([100 * getattr(m, attr) for m in fixes])
        if len(errors):
            ax.step(errors, np.arange(1, len(errors) + 1) / len(errors), where="post", label=label)
    ax.set_xlabel("positioning error (cm)"); ax.set_ylabel("CDF"); ax.set_ylim(0, 1.02)
    ax.set_title("CDF of the positioning error"); ax.grid(alpha=0.3); ax.legend()
    return _save(fig, path)


def latency_histogram(values_ms, path: Path, title: str) -> Path:
    """Figures 5.7–5.9: histogram of elapsed times."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    values = np.asarray(values_ms, float)
    ax.hist(values, bins=min(40, max(5, len(values) // 4)), color="tab:blue", edgecolor="white")
    digits = 1 if values.mean() >= 10 else 2          # the pose stage takes well under a millisecond
    ax.axvline(values.mean(), color="tab:red", ls="--", label=f"mean {values.mean():.{digits}f} ms")
    ax.set_xlabel("elapsed time (ms)"); ax.set_ylabel("images"); ax.set_title(title)
    ax.grid(alpha=0.3); ax.legend()
    return _save(fig, path)


def draw_all(matched: list[Matched], out: Path) -> list[Path]:
    """Every figure the data allows; returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    written = [estimates_2d(matched, out / "fig5_3_estimates_2d.png"),
               estimates_3d(matched, out / "fig5_4_estimates_3d.png")]
    if any(m.estimate_m is not None for m in matched):
        written += [error_bars(matched, out / "fig5_5_error_per_point.png"),
                    error_cdf(matched, out / "fig5_6_error_cdf.png")]
    split = [split_latency(m) for m in matched]
    detect = [d for d, _ in split if d is not None]
    pose = [p for _, p in split if p is not None]
    total = [m.elapsed_ms for m in matched if m.elapsed_ms is not None]
    if detect:
        written.append(latency_histogram(detect, out / "fig5_7_latency_detection.png",
                                         "Elapsed time: detection and identification"))
    if pose:
        written.append(latency_histogram(pose, out / "fig5_8_latency_pose.png",
                                         "Elapsed time: camera-to-world transformation"))
    if total:
        written.append(latency_histogram(total, out / "fig5_9_latency_total.png", "Elapsed time: complete system"))
    return written
