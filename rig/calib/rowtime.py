"""The sensor's row time (and exposure) from a photograph of one LED blinking at a known frequency.

A rolling-shutter row r integrates light over [r, r + E] rows of time (E = t_exp / t_row), so an
LED keyed on for a fraction D of each period shows, row by row, the fraction of that window it
was on: a square wave of period P = 1 / (f * t_row) rows box-filtered over E rows (flat tops
and bottoms joined by ramps E rows wide while E < min(D, 1 - D) * P). The disc's brightness
varies slowly across its rows (diffuser, vignetting), so the row profile is modelled as

    profile(r) = envelope(r) * on_fraction(r; P, phase, D, E) + background,

with a quadratic envelope and a constant background solved linearly for every (P, phase, D, E)
(variable projection), and those four fitted by nonlinear least squares over all the rows the
LED covers, started from the best of a grid about the sinusoid periodogram's lowest minima.
Uncertainties are the larger of the Jacobian's and a block jackknife's. The exposure is reported
where the ramps are resolved (E of 1.5 rows or more, 3 on a demosaiced image); an exposure much
shorter than a row leaves no measurable ramp. The rows are read through the positioning pipeline's
rig.vision.frames.FrameView (a raw mosaic's green samples: no demosaicing). No I/O here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from rig.errors import ImageError
from rig.vision.frames import FrameView, crop_pattern, image_to_view

log = logging.getLogger("rig.calib")

MIN_PERIODS = 1.5          # fewer stripes than this in the LED's image cannot give a period
EXPOSURE_MIN_ROWS = 1.5    # shorter ramps show in at most one row per edge: exposure not told
EXPOSURE_MAX_REL_STD = 0.2
DEMOSAIC_MIN_ROWS = 3.0    # demosaicing mixes neighbouring rows (~+0.3 row of ramp): demand longer ramps


@dataclass
class RowProfile:
    """Mean level of the central band of one LED's image, row by row."""
    rows: np.ndarray           # image row indices
    values: np.ndarray         # mean level per row, image units
    box: tuple[int, int, int, int]   # x0, y0, x1, y1 of the LED found

    @property
    def span_rows(self) -> int:
        return int(self.rows[-1] - self.rows[0] + 1)


@dataclass
class RowTimeFit:
    frequency_hz: float
    period_rows: float
    period_std_rows: float
    row_time_us: float
    row_time_std_us: float
    transition_rows: float        # E = exposure / row time
    transition_std_rows: float
    duty: float
    duty_std: float
    periods_seen: float
    residual_rms: float           # of the profile fit, in units of the envelope's level
    image_height: int
    demosaiced: bool = False      # measured on a demosaiced image (ramps look ~0.3 row wider)

    @property
    def exposure_us(self) -> float:
        return self.transition_rows * self.row_time_us

    @property
    def exposure_std_us(self) -> float:
        rel = np.hypot(self.transition_std_rows / max(self.transition_rows, 1e-9),
                       self.row_time_std_us / self.row_time_us)
        return float(self.exposure_us * rel)

    @property
    def exposure_resolved(self) -> bool:
        """Whether the exposure can be told from this photograph."""
        least = DEMOSAIC_MIN_ROWS if self.demosaiced else EXPOSURE_MIN_ROWS
        return (self.transition_rows >= least
                and self.transition_std_rows <= EXPOSURE_MAX_REL_STD * self.transition_rows)

    def to_json(self) -> dict:
        doc = {"frequency_hz": self.frequency_hz, "row_time_us": self.row_time_us,
               "row_time_std_us": self.row_time_std_us, "period_rows": self.period_rows,
               "period_std_rows": self.period_std_rows, "periods_seen": self.periods_seen,
               "duty": self.duty, "duty_std": self.duty_std, "transition_rows": self.transition_rows,
               "transition_std_rows": self.transition_std_rows, "residual_rms": self.residual_rms,
               "image_height": self.image_height, "demosaiced": self.demosaiced}
        if self.exposure_resolved:
            doc.update(exposure_us=self.exposure_us, exposure_std_us=self.exposure_std_us)
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in doc.items()}


# --- the LED and its row profile --------------------------------------------------------------

def led_row_profile(image, band: float = 0.35) -> RowProfile:
    """Find the brightest light in `image` (a FrameView, or a grey/RGB array) and average the
    central `band` of its width in every row.

    The light is found on a grey copy (a mosaic's 2x2 cells averaged): columns it covers are those
    whose brightest pixel is well above the background; its outline (an ellipse) comes from the
    chords of its brightly lit rows, so the rows of dark stripes inside it are found too. Only
    rows whose chord spans the whole band are kept. The row means come from the positioning
    pipeline's FrameView.row_means: a mosaic's raw green samples, an image's green channel.
    """
    view = image if isinstance(image, FrameView) else image_to_view(np.asarray(image))
    factor = 2 if view.is_mosaic else 1
    grey = view.coarse(factor)
    background = float(np.median(grey))
    peak = float(np.percentile(grey, 99.99))
    if peak - background <= 8 * _noise_level(grey):
        raise ImageError("no LED stands out from the background")
    threshold = background + 0.3 * (peak - background)
    x0, x1 = _longest_run(grey.max(axis=0) > threshold)
    window = grey[:, x0:x1 + 1]
    lit_rows = np.flatnonzero(window.max(axis=1) > threshold)
    y0, y1 = _largest_cluster(lit_rows, max_gap=max(2, (x1 - x0 + 1) // 2))
    xc, half_w, yc, half_h = (v * factor for v in _outline(window[y0:y1 + 1] > threshold, x0, y0))
    xc, yc = xc + (factor - 1) / 2, yc + (factor - 1) / 2          # coarse pixel centres -> full
    bx0, bx1 = int(np.ceil(xc - band * half_w)), int(np.floor(xc + band * half_w)) + 1
    reach = half_h * np.sqrt(1 - band ** 2) * 0.95
    r0, r1 = max(int(np.ceil(yc - reach)), 0), min(int(np.floor(yc + reach)), view.height - 1)
    if r1 - r0 < 8 or bx1 <= bx0:
        raise ImageError(f"the LED found near x {xc:.0f}, y {yc:.0f} is too small to measure stripes")
    rows = np.arange(r0, r1 + 1)
    values, _ = view.row_means(r0, np.full(len(rows), bx0), np.full(len(rows), min(bx1, view.width)))
    return RowProfile(rows, values.astype(np.float64), (int(round(xc - half_w)), int(round(yc - half_h)),
                                                        int(round(xc + half_w)), int(round(yc + half_h))))


def _outline(lit: np.ndarray, x0: int, y0: int) -> tuple[float, float, float, float]:
    """Centre and semi-axes (xc, a, yc, b) of an upright ellipse from the chords of lit rows:
    (chord / 2)^2 = a^2 (1 - (y - yc)^2 / b^2) is a quadratic in y, fitted to the rows that
    are lit over most of their chord."""
    counts = lit.sum(axis=1).astype(np.float64)
    ys = np.arange(lit.shape[0], dtype=np.float64)
    cols = np.arange(lit.shape[1], dtype=np.float64)
    good = counts >= 0.5 * counts.max()
    centres = (lit[good] * cols).sum(axis=1) / counts[good]
    xc = float(np.median(centres)) + x0
    if good.sum() >= 3:
        c2, c1, c0 = np.polyfit(ys[good], (counts[good] / 2) ** 2, 2)
        if c2 < 0:
            yc = -c1 / (2 * c2)
            a2 = c0 - c1 ** 2 / (4 * c2)
            if a2 > 0:
                return xc, float(np.sqrt(a2)), float(yc) + y0, float(np.sqrt(-a2 / c2))
    half = lit.shape[0] / 2           # too few lit rows for a fit: the lit span itself
    return xc, counts.max() / 2, float(y0 + half - 0.5), half


def _noise_level(grey: np.ndarray) -> float:
    diffs = np.diff(grey[::7, :].astype(np.float64), axis=1)
    return float(np.median(np.abs(diffs)) / 0.954 + 1e-6)


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        raise ImageError("no LED found")
    return _largest_cluster(idx, max_gap=1)


def _largest_cluster(idx: np.ndarray, max_gap: int) -> tuple[int, int]:
    """First and last index of the cluster holding the most members (gaps up to max_gap)."""
    breaks = np.flatnonzero(np.diff(idx) > max_gap)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [idx.size - 1]])
    best = int(np.argmax(ends - starts))
    return int(idx[starts[best]]), int(idx[ends[best]])


# --- the model --------------------------------------------------------------------------------

def on_fraction_rows(rows: np.ndarray, period: float, phase: float, duty: float, window: float) -> np.ndarray:
    """Fraction of the window [r, r + window] (rows) during which a square wave of `period`
    rows, on for `duty` of each cycle from cycle position `phase`, was on."""
    def on_time(x):
        cycles = x / period + phase
        whole = np.floor(cycles)
        return period * (whole * duty + np.minimum(cycles - whole, duty))
    return (on_time(rows + window) - on_time(rows)) / window


def _design(rows_norm: np.ndarray, wave: np.ndarray) -> np.ndarray:
    return np.stack([wave, wave * rows_norm, wave * rows_norm ** 2, np.ones_like(wave)], axis=1)


class _Model:
    """Variable projection: the residual of the best linear envelope for given nonlinear parameters.

    A square wave of on-time D*P box-filtered over E rows has the same shape as one of on-time E
    filtered over D*P rows (convolution commutes; the envelope absorbs the scale), so with a free
    duty the ramp is parametrised as E = ratio * D * P with ratio <= 1: the exposure is taken to
    be shorter than the LED's on-time. With a known duty E is free.
    theta = (P, phase, D, ratio) with a free duty, (P, phase, E) with a fixed one.
    """

    def __init__(self, profile: RowProfile, duty: float | None):
        self.rows = profile.rows.astype(np.float64)
        self.rows_norm = (self.rows - self.rows.mean()) / max(np.ptp(self.rows) / 2, 1)
        self.scale = max(float(np.ptp(profile.values)), 1e-9)
        self.values = profile.values / self.scale
        self.fixed_duty = duty

    def unpack(self, theta) -> tuple[float, float, float, float]:
        """(period, phase, duty, ramp rows) of a parameter vector."""
        if self.fixed_duty is None:
            period, phase, duty, ratio = theta
            return period, phase, duty, ratio * duty * period
        period, phase, window = theta
        return period, phase, self.fixed_duty, window

    def theta(self, period, phase, duty, window) -> np.ndarray:
        if self.fixed_duty is None:
            return np.array([period, phase, duty, min(window / (duty * period), 1.0)])
        return np.array([period, phase, window])

    def bounds(self, period0: float):
        if self.fixed_duty is None:
            return [period0 * 0.7, -1.0, 0.03, 0.002], [period0 * 1.4, 2.0, 0.97, 1.0]
        return [period0 * 0.7, -1.0, 0.05], [period0 * 1.4, 2.0, 3 * period0]

    def linear(self, theta):
        period, phase, duty, window = self.unpack(theta)
        design = _design(self.rows_norm, on_fraction_rows(self.rows, period, phase, duty, max(window, 1e-3)))
        coef, *_ = np.linalg.lstsq(design, self.values, rcond=None)
        if coef[0] <= 0:
            # The LED must be brighter when on: a negative envelope would let a wave of duty
            # 1 - D pose as one of duty D. Such parameters get the background-only fit.
            coef = np.array([0.0, 0.0, 0.0, float(np.mean(self.values))])
        return design, coef

    def residual(self, theta):
        design, coef = self.linear(theta)
        return design @ coef - self.values

    def cost(self, theta) -> float:
        return float(np.sum(self.residual(theta) ** 2))


def _coarse_periods(model: _Model, period_range: tuple[float, float], count: int = 4) -> list[float]:
    """The periods whose sinusoids (times a quadratic envelope) fit the profile best: the lowest
    local minima of the residual (with few stripes, or an uneven duty, the best is only roughly
    right, and not always the first)."""
    lo, hi = period_range
    span = np.ptp(model.rows)
    # Frequency steps a tenth of one cycle over the span: fine enough to start the fit.
    freqs = np.arange(1 / hi, 1 / lo, 0.1 / span)
    base = np.stack([np.ones_like(model.rows_norm), model.rows_norm, model.rows_norm ** 2], axis=1)
    costs = np.empty(len(freqs))
    for k, freq in enumerate(freqs):
        arg = 2 * np.pi * freq * model.rows
        design = np.concatenate([base, base * np.cos(arg)[:, None], base * np.sin(arg)[:, None]], axis=1)
        coef, *_ = np.linalg.lstsq(design, model.values, rcond=None)
        costs[k] = float(np.sum((design @ coef - model.values) ** 2))
    inner = np.flatnonzero((costs[1:-1] <= costs[:-2]) & (costs[1:-1] <= costs[2:])) + 1
    minima = sorted(set(inner.tolist()) | {int(np.argmin(costs))}, key=lambda k: costs[k])
    return [float(1 / freqs[k]) for k in minima[:count]]


def _best_start(model: _Model, periods: list[float]) -> np.ndarray:
    """Parameters to start from: the best of a grid of period (about each candidate), phase,
    duty and ramp width."""
    duties = [model.fixed_duty] if model.fixed_duty is not None else [0.25, 0.5, 0.75]
    best, best_cost = None, np.inf
    for candidate in periods:
        for period in candidate * np.linspace(0.8, 1.2, 25):
            for phase in np.arange(0, 1, 0.1):
                for duty in duties:
                    for window in (1.0, 0.2 * period * min(duty, 1 - duty)):
                        theta = model.theta(period, phase, duty, window)
                        cost = model.cost(theta)
                        if cost < best_cost:
                            best, best_cost = theta, cost
    return best


def fit_row_time(profile: RowProfile, frequency_hz: float, image_height: int, duty: float | None = None,
                 expected_row_time_us: float | None = None, demosaiced: bool = False) -> RowTimeFit:
    """Fit the stripe model to a row profile; the row time is 1 / (f * P)."""
    if not frequency_hz > 0:
        raise ImageError(f"LED frequency {frequency_hz} Hz must be positive")
    model = _Model(profile, duty)
    span = float(np.ptp(profile.rows))
    if expected_row_time_us:
        nominal = 1e6 / (frequency_hz * expected_row_time_us)
        period_range = (max(2.0, nominal / 1.5), min(span / MIN_PERIODS, nominal * 1.5))
    else:
        period_range = (2.0, span / MIN_PERIODS)
    if period_range[0] >= period_range[1]:
        raise ImageError(f"the LED spans {span:.0f} rows: too few for stripes of the expected period; "
                         "photograph it closer or choose a faster-blinking LED")
    theta0 = _best_start(model, _coarse_periods(model, period_range))
    lower, upper = model.bounds(theta0[0])
    theta0 = np.clip(theta0, np.array(lower) + 1e-9, np.array(upper) - 1e-9)
    fit = least_squares(model.residual, theta0, bounds=(lower, upper), x_scale="jac", method="trf",
                        diff_step=1e-6, xtol=1e-12, ftol=1e-12)
    period, phase, fitted_duty, window = model.unpack(fit.x)
    std = _derived_std(model, fit, lower, upper)
    # Floor: edges sharper than a row are located to no better than ~0.1 row each, and the
    # period comes from about two edges per period over the span seen.
    edge_sigma = 0.1 / max(window, 1.0)
    std[0] = max(std[0], edge_sigma * np.sqrt(12 / max(2 * span / period, 1)) / max(span / period, 1))
    period_std, duty_std, window_std = std[0], std[2], std[3]
    design, coef = model.linear(fit.x)
    envelope = coef[0] + coef[1] * model.rows_norm + coef[2] * model.rows_norm ** 2
    level = max(float(np.mean(np.abs(envelope))), 1e-9)
    row_time_us = 1e6 / (frequency_hz * period)
    result = RowTimeFit(frequency_hz, float(period), float(period_std), float(row_time_us),
                        float(row_time_us * period_std / period), float(window), float(window_std),
                        float(fitted_duty), float(duty_std), span / period,
                        float(np.sqrt(np.mean(fit.fun ** 2)) / level), int(image_height), demosaiced)
    log.info("row time %.4f ± %.4f µs from %.1f periods of %.3f rows", result.row_time_us,
             result.row_time_std_us, result.periods_seen, period)
    return result


def _derived_std(model: _Model, fit, lower, upper) -> np.ndarray:
    """1-sigma of (period, phase, duty, ramp rows): the larger of the Jacobian's estimate and a
    block jackknife's (which also holds where the model is imperfect or the edges are sharp)."""
    samples = _jackknife(model, fit.x, lower, upper)
    derived = np.array([model.unpack(t) for t in samples])
    n = len(samples)
    jack = np.sqrt((n - 1) / n * np.sum((derived - derived.mean(axis=0)) ** 2, axis=0))
    # Jacobian: propagate through unpack numerically.
    cov = _parameter_cov(fit, n_linear=4)
    base = np.array(model.unpack(fit.x))
    grad = np.empty((4, len(fit.x)))
    for j in range(len(fit.x)):
        step = np.zeros(len(fit.x))
        step[j] = 1e-7 * max(abs(fit.x[j]), 1.0)
        grad[:, j] = (np.array(model.unpack(fit.x + step)) - base) / step[j]
    analytic = np.sqrt(np.maximum(np.diag(grad @ cov @ grad.T), 0))
    return np.maximum(jack, analytic)


def _parameter_cov(fit, n_linear: int) -> np.ndarray:
    jac = fit.jac
    dof = max(len(fit.fun) - jac.shape[1] - n_linear, 1)
    variance = float(np.sum(fit.fun ** 2) / dof)
    try:
        return np.linalg.inv(jac.T @ jac) * variance
    except np.linalg.LinAlgError:
        return np.full((jac.shape[1], jac.shape[1]), np.inf)


def _jackknife(model: _Model, theta: np.ndarray, lower, upper, blocks: int = 5) -> np.ndarray:
    """The parameters refitted with each of `blocks` contiguous row blocks left out."""
    n = len(model.rows)
    edges = np.linspace(0, n, blocks + 1).astype(int)
    estimates = []
    for k in range(blocks):
        keep = np.ones(n, bool)
        keep[edges[k]:edges[k + 1]] = False
        def residual(t, keep=keep):
            return model.residual(t)[keep]
        refit = least_squares(residual, theta, bounds=(lower, upper), x_scale="jac", diff_step=1e-6,
                              xtol=1e-10, ftol=1e-10, max_nfev=200)
        estimates.append(refit.x)
    return np.array(estimates)


SELECT_TOLERANCE = 0.10      # a light is the one named when its row time is this close to the file's


@dataclass
class LitLight:
    """One light found in the photograph and the row time its stripes give at the named frequency."""
    box: tuple[int, int, int, int]           # x0, y0, x1, y1 of the light, full-resolution pixels
    row_time_us: float | None                # None: no stripes measurable
    reason: str = ""
    fit: RowTimeFit | None = None


def find_lights(view: FrameView, frequency_hz: float, expected_row_time_us: float | None) -> list[tuple]:
    """Boxes (x0, y0, x1, y1) of every light that stands out, brightest first: the positioning
    pipeline's detector, with the stripes of one light grouped as for an LED at `frequency_hz`
    (a slower one may come out in pieces, which then show too few stripes to be measured)."""
    from rig.vision.detect import DetectorSettings, detect_regions

    row_us = expected_row_time_us or 10.0           # unknown: a short row keeps stripes together
    slowest = min(frequency_hz, 1000.0)             # group as for the slowest LED the lights may be
    gap = 1e6 / (slowest * row_us) + 4              # up to a whole period dark (a low duty)
    factor = 4 if min(view.width, view.height) >= 800 else 2
    settings = DetectorSettings(factor, gap, nominal_diameter_px=8.0 * factor, min_visible_fraction=0.5)
    regions, _ = detect_regions(view, settings)
    return [r.bbox for r in regions if not r.touches_border]


def _sub_view(view: FrameView, box) -> FrameView:
    x0, y0, x1, y1 = box
    pattern = None if view.pattern is None else crop_pattern(view.pattern, x0, y0)
    return FrameView(view.data[y0:y1, x0:x1], pattern=pattern, black_level=view.black_level)


def survey_lights(view: FrameView, frequency_hz: float, expected_row_time_us: float | None) -> list[LitLight]:
    """Every light of the photograph with the row time its stripes would give at `frequency_hz`."""
    lights = []
    for box in find_lights(view, frequency_hz, expected_row_time_us):
        try:
            fit = fit_row_time(led_row_profile(_sub_view(view, box)), frequency_hz, view.height)
            lights.append(LitLight(box, fit.row_time_us, fit=fit))
        except ImageError as exc:
            lights.append(LitLight(box, None, str(exc)))
    return lights


def choose_light(lights: list[LitLight], frequency_hz: float, expected_row_time_us: float | None) -> LitLight:
    """The light blinking at `frequency_hz`: the only one lit, or among several the one whose
    stripes give the camera file's row time. ImageError when that cannot be told."""
    measurable = [light for light in lights if light.row_time_us is not None]
    if len(lights) <= 1 or len(measurable) == 1 and expected_row_time_us is None:
        if not measurable:
            raise ImageError(lights[0].reason if lights else "no LED found")
        return measurable[0]
    if expected_row_time_us is None:
        raise ImageError(f"{len(lights)} lights are lit and the camera file has no row time to tell which "
                         f"blinks at {frequency_hz:g} Hz: switch off all LEDs but that one")
    def off(light):
        return abs(light.row_time_us / expected_row_time_us - 1)
    best = min(measurable, key=off, default=None)
    if best is None or off(best) > SELECT_TOLERANCE:
        seen = ", ".join(f"{frequency_hz * light.row_time_us / expected_row_time_us:.0f} Hz" for light in measurable)
        raise ImageError(f"{len(lights)} lights are lit and none blinks at {frequency_hz:g} Hz at the camera "
                         f"file's row time {expected_row_time_us:g} µs (they blink at about {seen or 'nothing measurable'}): "
                         "switch off all LEDs but the one named, or check --led-frequency")
    return best


def measure_row_time(image, frequency_hz: float, duty: float | None = None,
                     expected_row_time_us: float | None = None) -> RowTimeFit:
    """Row time of the sensor that took `image` showing an LED blinking at `frequency_hz`: a
    FrameView (a raw mosaic is measured on its green samples, the best case) or a grey/RGB array.

    Where several lights are lit, the one measured is the one whose stripes give about the
    `expected_row_time_us` (the camera file's); without it, several lights are an error."""
    view = image if isinstance(image, FrameView) else image_to_view(np.asarray(image))
    if not frequency_hz > 0:
        raise ImageError(f"LED frequency {frequency_hz} Hz must be positive")
    lights = survey_lights(view, frequency_hz, expected_row_time_us)
    if len(lights) > 1:
        chosen = choose_light(lights, frequency_hz, expected_row_time_us)
        log.info("%d lights lit; measured the one at %s", len(lights), chosen.box)
        fit = chosen.fit
        fit.demosaiced = not view.is_mosaic
        if duty is not None:
            fit = fit_row_time(led_row_profile(_sub_view(view, chosen.box)), frequency_hz, view.height, duty,
                               chosen.row_time_us, demosaiced=not view.is_mosaic)
        return fit
    return fit_row_time(led_row_profile(view), frequency_hz, view.height, duty,
                        demosaiced=not view.is_mosaic)
