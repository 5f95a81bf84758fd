"""The sensor's row time (and exposure) from a photograph of one LED blinking at a known frequency.

A rolling-shutter row r integrates light over [r, r + E] rows of time (E = t_exp / t_row), so an
LED keyed on for a fraction D of each period shows, row by row, the fraction of that window it
was on: a square wave of period P = 1 / (f * t_row) rows box-filtered over E rows (flat tops
and bottoms joined by ramps E rows wide while E < min(D, 1 - D) * P). The disc's brightness
varies slowly across its rows (diffuser, vignetting), so the row profile is modelled as

    profile(r) = envelope(r) * on_fraction(r; P, phase, D, E) + background,

with a quadratic envelope and a constant background solved linearly for every (P, phase, D, E)
(variable projection), and those four fitted by nonlinear least squares over all the rows the
LED covers. The uncertainties come from the fit's Jacobian and residuals. The exposure is
reported where the ramps are resolved (E of a row or more); an exposure much shorter than a
row leaves no measurable ramp. Pure functions of arrays: no I/O.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from rig.errors import ImageError

log = logging.getLogger("rig.calib")

MIN_PERIODS = 1.5          # fewer stripes than this in the LED's image cannot give a period
EXPOSURE_MIN_ROWS = 0.8    # below this the ramps are unresolved and the exposure is not reported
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

def led_row_profile(grey: np.ndarray, band: float = 0.35) -> RowProfile:
    """Find the brightest light in `grey` and average the central `band` of its width per row.

    Columns the light covers are those whose brightest pixel is well above the background. The
    light's outline (an ellipse) comes from the chords of its brightly lit rows, so the rows
    of dark stripes inside it are found too; only rows whose chord spans the whole band are kept.
    """
    grey = np.asarray(grey, dtype=np.float32)
    background = float(np.median(grey))
    peak = float(np.percentile(grey, 99.99))
    if peak - background <= 8 * _noise_level(grey):
        raise ImageError("no LED stands out from the background")
    threshold = background + 0.3 * (peak - background)
    x0, x1 = _longest_run(grey.max(axis=0) > threshold)
    window = grey[:, x0:x1 + 1]
    lit_rows = np.flatnonzero(window.max(axis=1) > threshold)
    y0, y1 = _largest_cluster(lit_rows, max_gap=max(2, (x1 - x0 + 1) // 2))
    xc, half_w, yc, half_h = _outline(window[y0:y1 + 1] > threshold, x0, y0)
    bx0, bx1 = int(np.ceil(xc - band * half_w)), int(np.floor(xc + band * half_w))
    reach = half_h * np.sqrt(1 - band ** 2) * 0.95
    r0, r1 = max(int(np.ceil(yc - reach)), 0), min(int(np.floor(yc + reach)), grey.shape[0] - 1)
    if r1 - r0 < 8 or bx1 < bx0:
        raise ImageError(f"the LED found at x {x0}..{x1}, y {y0}..{y1} is too small to measure stripes")
    rows = np.arange(r0, r1 + 1)
    values = grey[r0:r1 + 1, bx0:bx1 + 1].mean(axis=1).astype(np.float64)
    return RowProfile(rows, values, (int(round(xc - half_w)), int(round(yc - half_h)),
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
    """Variable projection: the residual of the best linear envelope for given (P, phase, D, E)."""

    def __init__(self, profile: RowProfile, duty: float | None):
        self.rows = profile.rows.astype(np.float64)
        self.rows_norm = (self.rows - self.rows.mean()) / max(np.ptp(self.rows) / 2, 1)
        self.scale = max(float(np.ptp(profile.values)), 1e-9)
        self.values = profile.values / self.scale
        self.fixed_duty = duty

    def unpack(self, theta):
        if self.fixed_duty is None:
            return theta[0], theta[1], theta[2], theta[3]
        return theta[0], theta[1], self.fixed_duty, theta[2]

    def linear(self, theta):
        period, phase, duty, window = self.unpack(theta)
        design = _design(self.rows_norm, on_fraction_rows(self.rows, period, phase, duty, window))
        coef, *_ = np.linalg.lstsq(design, self.values, rcond=None)
        return design, coef

    def residual(self, theta):
        design, coef = self.linear(theta)
        return design @ coef - self.values


def _coarse_period(model: _Model, period_range: tuple[float, float]) -> float:
    """The period whose sinusoid (times a quadratic envelope) best fits the profile."""
    lo, hi = period_range
    span = np.ptp(model.rows)
    # Frequency steps a tenth of one cycle over the span: fine enough to start the fit.
    freqs = np.arange(1 / hi, 1 / lo, 0.1 / span)
    base = np.stack([np.ones_like(model.rows_norm), model.rows_norm, model.rows_norm ** 2], axis=1)
    best, best_cost = None, np.inf
    for freq in freqs:
        arg = 2 * np.pi * freq * model.rows
        design = np.concatenate([base, base * np.cos(arg)[:, None], base * np.sin(arg)[:, None]], axis=1)
        coef, *_ = np.linalg.lstsq(design, model.values, rcond=None)
        cost = float(np.sum((design @ coef - model.values) ** 2))
        if cost < best_cost:
            best, best_cost = 1 / freq, cost
    return float(best)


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
    period0 = _coarse_period(model, period_range)
    theta0 = _best_start(model, period0)
    lower = [period0 * 0.8, -1.0] + ([0.03] if duty is None else []) + [0.05]
    upper = [period0 * 1.2, 2.0] + ([0.97] if duty is None else []) + [3 * period0]
    theta0 = np.clip(theta0, np.array(lower) + 1e-9, np.array(upper) - 1e-9)
    fit = least_squares(model.residual, theta0, bounds=(lower, upper), x_scale="jac", method="trf",
                        diff_step=1e-6, xtol=1e-12, ftol=1e-12)
    period, phase, fitted_duty, window = model.unpack(fit.x)
    std = np.maximum(_parameter_std(fit, n_linear=4), _jackknife_std(model, fit.x, lower, upper))
    # Floor: edges sharper than a row are located to no better than ~0.1 row each, and the
    # period comes from about two edges per period over the span seen.
    edge_sigma = 0.1 / max(window, 1.0)
    std[0] = max(std[0], edge_sigma * np.sqrt(12 / max(2 * span / period, 1)) / max(span / period, 1))
    if duty is None:
        period_std, duty_std, window_std = std[0], std[2], std[3]
    else:
        period_std, duty_std, window_std = std[0], 0.0, std[2]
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


def _best_start(model: _Model, period: float) -> np.ndarray:
    """Period, phase, duty and ramp width to start from: the best of a grid about `period`
    (a sinusoid's period is only roughly right when few stripes are seen)."""
    duty = [] if model.fixed_duty is not None else [0.5]
    best, best_cost = None, np.inf
    for trial_period in period * np.linspace(0.85, 1.15, 31):
        for phase in np.arange(0, 1, 0.05):
            for window in (0.5, 2.0, 0.25 * trial_period):
                theta = np.array([trial_period, phase] + duty + [window], dtype=np.float64)
                cost = float(np.sum(model.residual(theta) ** 2))
                if cost < best_cost:
                    best, best_cost = theta, cost
    return best


def _parameter_std(fit, n_linear: int) -> np.ndarray:
    """1-sigma of the nonlinear parameters from the Jacobian and the residual variance."""
    jac = fit.jac
    dof = max(len(fit.fun) - jac.shape[1] - n_linear, 1)
    variance = float(np.sum(fit.fun ** 2) / dof)
    try:
        cov = np.linalg.inv(jac.T @ jac) * variance
    except np.linalg.LinAlgError:
        return np.full(jac.shape[1], np.inf)
    return np.sqrt(np.maximum(np.diag(cov), 0))


def _jackknife_std(model: _Model, theta: np.ndarray, lower, upper, blocks: int = 5) -> np.ndarray:
    """Spread of the parameters refitted with each of `blocks` contiguous row blocks left out:
    an uncertainty that also holds where the model is imperfect or the edges are sharp (where
    the Jacobian alone is overconfident)."""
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
    estimates = np.array(estimates)
    return np.sqrt((blocks - 1) / blocks * np.sum((estimates - estimates.mean(axis=0)) ** 2, axis=0))


def measure_row_time(grey: np.ndarray, frequency_hz: float, duty: float | None = None,
                     expected_row_time_us: float | None = None, demosaiced: bool = False) -> RowTimeFit:
    """Row time of the sensor that took `grey` (one LED blinking at `frequency_hz`); `demosaiced`
    says whether `grey` was interpolated from a mosaic (rather than raw green samples)."""
    profile = led_row_profile(grey)
    return fit_row_time(profile, frequency_hz, grey.shape[0], duty, expected_row_time_us, demosaiced)
