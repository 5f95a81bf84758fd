"""Measurements of one striped luminaire disc in an 8-bit image, the same for a real and a rendered one.

`disc_stats(green, centre)` reads what makes a disc look real: its lit diameter, the level and
share of its clipped plateau, the face's level against the plateau, how bright the outer band
(the ring) gets, stripe contrast, how soft the rim is and the face's pixel noise. The appearance
models' parameters were set from these numbers on the real thesis frame, and the appearance
test holds renders to them.

`glow_stats(grey, centre)` does the same for a bare LED that is a glow (a clipped core in light
that falls off over the whole LED, as a phone's frames show them): its width at four levels; the
phone scenarios' BareLed was set from it on the real Lumia frames.
"""

from __future__ import annotations

import numpy as np


def disc_stats(green: np.ndarray, centre_guess: tuple[float, float], half: int = 130,
               lit_threshold: float = 30.0) -> dict:
    """Statistics of the disc nearest `centre_guess` in an 8-bit channel (fully inside the image)."""
    g = np.asarray(green, dtype=np.float64)
    gx, gy = centre_guess
    x0, y0 = int(max(gx - half, 0)), int(max(gy - half, 0))
    c = g[y0:int(gy + half), x0:int(gx + half)]
    ys, xs = np.nonzero(c > lit_threshold)
    if xs.size == 0:
        raise ValueError(f"no pixel above {lit_threshold} near {centre_guess}")
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    radius = (xs.max() - xs.min() + 1) / 2
    plateau = float(np.median(c[c >= 0.9 * np.percentile(c[c > lit_threshold], 99.5)]))
    on = _on_rows(c, cx, radius)
    core = on & np.roll(on, 1) & np.roll(on, -1) & np.roll(on, 2) & np.roll(on, -2)
    yy, xx = np.mgrid[:c.shape[0], :c.shape[1]]
    rho = np.hypot(xx - cx, yy - cy) / radius
    disc = core[:, None] & (rho < 1.0)
    dim = c < 0.8 * plateau
    face = float(np.median(c[disc & dim & (rho > 0.45) & (rho < 0.75)]))
    outer = float(np.percentile(c[disc & dim & (rho > 0.75) & (rho < 0.95)], 90))
    inside = (np.arange(c.shape[0]) > ys.min() + 3) & (np.arange(c.shape[0]) < ys.max() - 3)
    chord = slice(int(cx - 0.7 * radius), int(cx + 0.7 * radius))
    off = float(np.median(c[~on & inside][:, chord]))
    lit = float(np.median(c[disc & dim]))
    d = np.diff(c, axis=1)[(disc & dim & (rho > 0.4) & (rho < 0.7))[:, 1:]]
    return {"diameter_px": 2 * radius, "plateau": plateau, "face_over_plateau": face / plateau,
            "outer_p90_over_face": outer / face, "plateau_fraction": float(np.mean(c[disc] >= 0.9 * plateau)),
            "stripe_contrast": (lit - off) / (lit + off), "rim_10_50_px": _rim_width(c, core, cx, cy, radius),
            "face_noise": float(np.sqrt(np.pi / 2) * np.mean(np.abs(d - np.median(d))) / np.sqrt(2))}


def _on_rows(c: np.ndarray, cx: float, radius: float) -> np.ndarray:
    """Rows inside an on stripe: their 20th percentile over the central chord is lit."""
    chord = c[:, int(cx - 0.7 * radius):int(cx + 0.7 * radius)]
    level = np.percentile(chord, 20, axis=1)
    lit = level[level > 5]
    return level > (0.5 * np.median(lit) if lit.size else 5)


def _rim_width(c, core, cx, cy, radius) -> float:
    """Pixels from 50 % to 10 % of the outer band's level, along the on rows near the centre,
    averaged over both sides."""
    rows = np.nonzero(core & (np.abs(np.arange(c.shape[0]) - cy) < 0.6 * radius))[0]
    line = c[rows].mean(0)
    widths = []
    for side in (-1, 1):
        xs = np.arange(int(cx), int(np.clip(cx + side * 1.2 * radius, 0, c.shape[1] - 1)), side)
        prof = line[xs]
        level = np.median(prof[int(0.8 * radius):int(0.9 * radius)])
        last10 = np.nonzero(prof > 0.1 * level)[0].max()
        above50 = np.nonzero(prof[:last10] > 0.5 * level)[0]
        widths.append(float(last10 - above50.max()) if above50.size else np.nan)
    return float(np.mean(widths))


GLOW_LEVELS = (250, 128, 32, 8)      # of 255: clipped, half, an eighth, a thirty-second


def glow_stats(grey: np.ndarray, centre_guess: tuple[float, float], half: int = 150) -> dict:
    """What makes a bare LED look real, in an 8-bit channel: how wide its light is at each of
    GLOW_LEVELS (px, along the envelope of its bright stripes: the brightest value of each column
    near it, the run of columns at that level through its brightest one), the share of its lit
    pixels (above 8) that reach half its peak (a plateau: most of them; a glow: few), and the
    background's noise (JPEG ringing and sensor noise, robust sigma)."""
    g = np.asarray(grey, dtype=np.float64)
    gx, gy = int(centre_guess[0]), int(centre_guess[1])
    c = g[max(gy - half, 0):gy + half, max(gx - half, 0):gx + half]
    envelope = c.max(axis=0)
    widths = {}
    top = int(np.argmax(envelope))
    for level in GLOW_LEVELS:
        below = np.flatnonzero(envelope < level)
        left, right = below[below < top], below[below > top]
        reach = (right[0] if right.size else envelope.size) - (left[-1] + 1 if left.size else 0)
        widths[f"width_{level}_px"] = float(reach) if envelope[top] >= level else 0.0
    lit = c[c > 8]
    edge = np.concatenate([c[:10].ravel(), c[-10:].ravel()])
    noise = 1.4826 * float(np.median(np.abs(edge - np.median(edge))))
    return {**widths, "half_peak_share": float(np.mean(lit >= 0.5 * lit.max())) if lit.size else 0.0,
            "peak": float(c.max()), "background_noise": noise}
