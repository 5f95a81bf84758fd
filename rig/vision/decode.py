"""LED identification from physics: the blink frequency in a luminaire's row profile.

A rolling-shutter sensor exposes row r at t0 + r * t_row, so an LED keyed at f Hz lights its rows
with a period of 1 / (f * t_row) rows. `RowProfile` holds the mean brightness of the luminaire's
chord in each sensor row; `estimate_frequency` divides out the slowly varying envelope (diffuser,
vignetting, chord length) and fits a sinusoid on a fine frequency grid (a weighted generalised
Lomb-Scargle periodogram), refined between grid points to sub-bin precision. The fundamental of an
on-off wave is always its strongest harmonic (|sin(n x)| <= n |sin x|), so the highest peak in the
room's band is the blink frequency even for square waves.

`FrequencyDecoder` matches that frequency against the room's table with a likelihood score per
LED and an explicit "none of them" hypothesis, so an unknown light is rejected rather than forced
onto the nearest ID. It implements the `IdClassifier` interface that a learned classifier (ONNX)
implements too, so the two can replace each other or vote (`combine_scores`).

All luminaires of one frame share one row time, and a camera file's row time can be a few per
cent off (the thesis quotes 18 us, its frames show 18.9). A frequency measured with the file's
row time is the true one times t_frame / t_file, the same factor for every luminaire:
`FrequencyDecoder.common_scale` fits that factor (bounded, +-10 %) jointly with the IDs over all
luminaires of a frame, and `decode(profile, scale)` divides it out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Protocol

import numpy as np

from rig.model.room import Room

# A blinking LED's spectral peak stands this many times above its disc's noise floor at least
# (peak_to_floor). Measured (docs/benchmarks.md, "Evidence of modulation"): the real LEDs of the
# thesis and Lumia frames 29-1600x, simulated phone LEDs 44x and more, the shortest phone-like
# profiles (tests/test_decode_phone.py) 7.6x; unmodulated windows, lamps and glints up to 24x in
# a JPEG, and a smooth raw disc's slope into the band's edge far more. So the ratio does not tell
# a window from an LED: the depth (min_contrast) does; the ratio is a second test, at half the
# lowest LED reading, that a flat or noise-only profile fails.
MIN_PEAK_RATIO = 4.0
FLOOR_BINS = 10          # how far around the peak its noise floor is taken (peak_to_floor)


@dataclass(frozen=True)
class RowProfile:
    """Per sensor row: mean brightness of one luminaire's chord (black level removed)."""
    rows: np.ndarray        # sensor row index of each sample (full-resolution rows)
    values: np.ndarray      # mean brightness over the chord in that row
    weights: np.ndarray     # how many pixels were averaged (the chord length)
    row_time_s: float       # time between consecutive rows of this image

    def normalised(self, degree: int = 2) -> np.ndarray:
        """Stripe modulation q(r) = values / envelope - 1, the envelope a weighted polynomial."""
        return self.values / self.envelope(degree) - 1.0

    def envelope(self, degree: int = 2) -> np.ndarray:
        """The slowly varying level under the stripes: a weighted polynomial of `degree`, never
        below half the mean (a polynomial fitted to one or two stripes can dip to zero)."""
        mean = max(float(np.dot(self.values, self.weights) / self.weights.sum()), 1e-9)
        if len(self.rows) <= degree + 2:
            return np.full_like(self.values, mean)
        span = max(float(self.rows[-1] - self.rows[0]), 1.0)
        x = (self.rows - self.rows[0]) / span * 2 - 1
        basis = np.vander(x, degree + 1)
        # weighted least squares by its normal equations: a (degree + 1)-square system, well
        # conditioned on [-1, 1] (lstsq's general machinery costs more than the whole fit)
        weighted = basis * self.weights[:, None]
        coeffs = np.linalg.solve(weighted.T @ basis, weighted.T @ self.values)
        return np.maximum(basis @ coeffs, 0.5 * mean)


@dataclass(frozen=True)
class FrequencyEstimate:
    frequency_hz: float
    sigma_hz: float         # 1-sigma uncertainty (Cramer-Rao-like, inflated for model mismatch)
    amplitude: float        # stripe contrast: amplitude of the fundamental in q(r) (square wave ~1.27)
    explained: float        # fraction of q's variance the sinusoid explains, 0..1
    rows: int               # how many rows carried the estimate
    peak_ratio: float = math.inf    # the peak's power over the profile's median periodogram power
                                    # away from it (its noise floor); inf: not measured


def frequency_band(room: Room, margin: float = 0.25) -> tuple[float, float]:
    """The band worth searching: the room's frequencies widened by `margin` either side."""
    freqs = room.frequencies
    return float(freqs.min()) * (1 - margin), float(freqs.max()) * (1 + margin)


def estimate_frequency(profile: RowProfile, f_lo: float, f_hi: float,
                       oversample: int = 16, candidates: int = 3) -> FrequencyEstimate | None:
    """Blink frequency of a row profile within [f_lo, f_hi] Hz; None when too few rows.
    candidates: how many of the spectrum's highest peaks the exact fit tries (1: the highest
    only, for a caller that checks the answer against what it expects)."""
    n = len(profile.rows)
    if n < 8:
        return None
    nyquist = 0.5 / profile.row_time_s
    f_hi = min(f_hi, 0.98 * nyquist)
    if f_hi <= f_lo:
        return None
    # A polynomial envelope needs several stripes under it, or it follows the stripes.
    periods = n * profile.row_time_s * f_lo
    q = profile.normalised(degree=0 if periods < 2 else 1 if periods < 4 else 2)
    w = profile.weights / profile.weights.sum()
    t = (profile.rows - 0.5 * (profile.rows[0] + profile.rows[-1])) * profile.row_time_s
    duration = n * profile.row_time_s
    # Coarse search: the FFT of the weighted profile (4x zero padding) over the band; then the
    # exact weighted fit on a fine grid around its three highest peaks decides.
    step = 1.0 / (duration * oversample)
    offsets = step * np.arange(-oversample // 2, oversample // 2 + 1)
    grids, phasors = [], []
    for f_c in _fft_peaks(q, w, profile.row_time_s, f_lo, f_hi, count=candidates, within=0.3):
        grid = f_c + offsets
        keep = (grid >= f_lo) & (grid <= f_hi)
        if keep.any():
            grids.append(grid[keep])
            phasors.append(_grid_phasors(grid[0], step, grid.size, t)[keep])
    best = (-1.0, f_lo)
    if grids:
        fraction = _phasor_fit(np.concatenate(phasors), q, w)[0]      # all grids in one fit
        at = 0
        for grid in grids:
            part = fraction[at:at + grid.size]
            at += grid.size
            f_peak, frac = _parabolic_peak(grid, part, int(np.argmax(part)))
            if frac > best[0]:
                best = (frac, f_peak)
    f_peak = best[1]
    frac_peak, a, b, total = _sinusoid_fit(np.array([f_peak]), t, q, w)
    amplitude = float(np.hypot(a[0], b[0]))
    explained = min(max(float(frac_peak[0]), 0.0), 1.0)
    residual_var = max(total * (1 - explained), 1e-12)
    sigma_omega = math.sqrt(12 * residual_var / (max(amplitude, 1e-6) ** 2 * n * (n * n - 1)))
    # Residuals are square-wave harmonics and envelope error, not white noise: inflate.
    sigma_hz = 2.5 * sigma_omega / (2 * math.pi * profile.row_time_s) + 0.05 * step * oversample
    return FrequencyEstimate(float(f_peak), float(sigma_hz), amplitude, explained, n,
                             peak_to_floor(q, w, profile.row_time_s, float(f_peak)))


def peak_to_floor(q: np.ndarray, w: np.ndarray, row_time_s: float, f_peak: float) -> float:
    """How far the spectral peak at f_peak stands above the profile's own noise floor: the
    Hann-windowed, weighted profile's periodogram at the peak over its median around the peak
    (within FLOOR_BINS resolution bins of it, not under a quarter of it, more than 2.5 bins off it
    and 2 off its second harmonic). Local, and windowed, so that neither the spectrum's far tail
    nor the peak's own sidelobes set the floor. inf where too little spectrum is left to tell
    (under two bins)."""
    n = len(q)
    nfft = 1 << int(np.ceil(np.log2(4 * n)))
    window = _hann_window(n)[0]
    power = np.abs(np.fft.rfft(window * w * (q - np.dot(w, q)), nfft)) ** 2
    freqs = np.arange(power.size) / (nfft * row_time_s)
    bin_hz = 1.0 / (n * row_time_s)
    offset = np.abs(freqs - f_peak)
    near = offset <= bin_hz
    away = ((offset > 2.5 * bin_hz) & (offset <= FLOOR_BINS * bin_hz) & (freqs >= 0.25 * f_peak)
            & (np.abs(freqs - 2 * f_peak) > 2 * bin_hz))
    if not near.any() or np.count_nonzero(away) < 2 * nfft // n:
        return math.inf
    return float(power[near].max() / max(float(np.median(power[away])), 1e-300))


def hann_frequency(profile: RowProfile, f_lo: float, f_hi: float) -> FrequencyEstimate | None:
    """The plain reading: the highest peak in [f_lo, f_hi] of the Hann-windowed spectrum of the
    profile over its mean (16x zero padding, log-parabolic interpolation). The window, not an
    envelope model, keeps the disc's slow brightness out of the band. Its sigma is a tenth of a
    bin (1 / duration): coarser than the sinusoid fit, independent of it."""
    n = len(profile.rows)
    if n < 8:
        return None
    v = profile.values / max(float(profile.values.mean()), 1e-9) - 1.0
    window, window_sum = _hann_window(n)
    nfft = 1 << int(np.ceil(np.log2(16 * n)))
    centred = v - v.mean()
    spectrum = np.abs(np.fft.rfft(centred * window, nfft))
    freqs = np.arange(spectrum.size) / (nfft * profile.row_time_s)
    inside = np.flatnonzero((freqs >= f_lo) & (freqs <= min(f_hi, 0.98 * freqs[-1])))
    if inside.size == 0:
        return None
    k = int(inside[np.argmax(spectrum[inside])])
    shift = 0.0
    if 0 < k < spectrum.size - 1:
        a, b, c = np.log(spectrum[k - 1:k + 2] + 1e-12)
        denom = a - 2 * b + c
        shift = min(max(float(0.5 * (a - c) / denom), -0.5), 0.5) if denom < 0 else 0.0
    f = (k + shift) / (nfft * profile.row_time_s)
    amplitude = 2 * float(spectrum[k]) / window_sum
    variance = max(float(centred @ centred) / n, 1e-12)        # np.var(v), without its machinery
    duration = n * profile.row_time_s
    return FrequencyEstimate(float(f), 0.1 / duration, amplitude,
                             min(max(0.5 * amplitude ** 2 / variance, 0.0), 1.0), n,
                             peak_to_floor(centred, np.full(n, 1.0 / n), profile.row_time_s, float(f)))


@lru_cache(maxsize=256)
def _hann_window(n: int) -> tuple[np.ndarray, float]:
    """np.hanning(n) (read-only) and its sum: a stream asks for the same few lengths."""
    window = np.hanning(n)
    window.flags.writeable = False
    return window, float(window.sum())


def _fft_peaks(q: np.ndarray, w: np.ndarray, row_time_s: float, f_lo: float, f_hi: float,
               count: int, within: float) -> list[float]:
    """Frequencies of the highest local maxima of the weighted profile's spectrum in the band
    (at most `count`, and only those with at least `within` of the highest one's power)."""
    n = len(q)
    nfft = 1 << int(np.ceil(np.log2(4 * n)))
    spectrum = np.abs(np.fft.rfft(w * (q - np.dot(w, q)), nfft)) ** 2
    freqs = np.arange(spectrum.size) / (nfft * row_time_s)
    inside = np.flatnonzero((freqs >= f_lo) & (freqs <= f_hi))
    if inside.size == 0:
        return []
    sub = spectrum[inside]
    rising = np.concatenate([[True], sub[1:] >= sub[:-1]])
    falling = np.concatenate([sub[:-1] >= sub[1:], [True]])
    peaks = np.flatnonzero(rising & falling)
    peaks = peaks[np.argsort(-sub[peaks], kind="stable")]
    return [float(freqs[inside[i]]) for i in peaks[:count] if sub[i] >= within * sub[peaks[0]]]


def _sinusoid_fit(freqs: np.ndarray, t: np.ndarray, q: np.ndarray, w: np.ndarray):
    """Weighted least-squares fit of c + a cos + b sin at each frequency (generalised Lomb-Scargle)."""
    return _phasor_fit(np.exp(2j * np.pi * np.outer(freqs, t)), q, w)


def _grid_phasors(f_first: float, step: float, count: int, t: np.ndarray) -> np.ndarray:
    """e^(2 pi i f t) for f = f_first + k step, k < count, (count, len(t)): each row the one
    before turned by e^(2 pi i step t), so two exponentials of len(t) make the whole grid (an
    exponential per element costs several times a complex product here)."""
    rows = np.empty((count, len(t)), np.complex128)
    rows[0] = np.exp(2j * np.pi * f_first * t)
    rows[1:] = np.exp(2j * np.pi * step * t)
    return np.cumprod(rows, axis=0, out=rows)


def _phasor_fit(turn: np.ndarray, q: np.ndarray, w: np.ndarray):
    """_sinusoid_fit from the phasors e^(i phase), one row per frequency. The sums over rows are
    taken on the phasor and its square (cos^2 = (1 + cos 2x) / 2, sin^2 = (1 - cos 2x) / 2,
    cos sin = sin 2x / 2): three complex products instead of eight real ones."""
    qc = q - np.dot(w, q)
    total = float(np.dot(w, qc * qc))
    wsum = float(w.sum())
    first = turn @ w                            # cm + i sm
    double = (turn * turn) @ w                  # sum w cos 2x + i sum w sin 2x
    fitted = turn @ (w * qc)                    # yc + i ys
    cm, sm = first.real, first.imag
    cc = 0.5 * (wsum + double.real) - cm * cm
    ss = 0.5 * (wsum - double.real) - sm * sm
    cs = 0.5 * double.imag - cm * sm
    yc, ys = fitted.real, fitted.imag
    det = np.maximum(cc * ss - cs * cs, 1e-18)
    a = (yc * ss - ys * cs) / det
    b = (ys * cc - yc * cs) / det
    fraction = (a * yc + b * ys) / max(total, 1e-18)
    return fraction, a, b, total


def _parabolic_peak(grid: np.ndarray, values: np.ndarray, k: int) -> tuple[float, float]:
    if k == 0 or k == len(grid) - 1:
        return float(grid[k]), float(values[k])
    y0, y1, y2 = values[k - 1], values[k], values[k + 1]
    denom = y0 - 2 * y1 + y2
    shift = 0.0 if denom >= 0 else 0.5 * (y0 - y2) / denom
    shift = min(max(float(shift), -0.5), 0.5)
    return float(grid[k] + shift * (grid[1] - grid[0])), float(y1 - 0.25 * (y0 - y2) * shift)


class IdClassifier(Protocol):
    """Anything that scores a luminaire crop against the room's LEDs.

    `scores(crop, profile, crop_row_time_s)` gets the luminaire's grey crop (float32, background
    removed), its row profile (full-resolution sensor rows) and the time between the crop's rows
    (the profile's row time times the crop's downscale; None: the profile's), and returns one score in [0, 1] per LED of the room, in room order; the scores
    sum to at most 1, the rest being "none of these". A learned ONNX classifier implements the
    same method; `replaces_physics = True` on it makes the Locator use it alone, otherwise the
    two vote (`combine_scores`).
    """

    def scores(self, crop: np.ndarray, profile: RowProfile,
               crop_row_time_s: float | None = None) -> np.ndarray: ...


@dataclass(frozen=True)
class Decoded:
    """What the frequency decoder concluded about one luminaire."""
    estimate: FrequencyEstimate | None
    scores: np.ndarray      # per room LED
    best: int               # index into room.leds, or -1 when rejected
    reason: str = ""        # why it was rejected

    @property
    def score(self) -> float:
        return float(self.scores[self.best]) if self.best >= 0 else 0.0

    @property
    def abstains(self) -> bool:
        """No measurement, so no evidence either way: in a vote the other stage decides alone."""
        return self.estimate is None


class FrequencyDecoder:
    """Matches a luminaire's blink frequency against the room's table.

    rel_tolerance: how far a real LED may drift from its nominal frequency (relative), added in
    quadrature to the estimate's own uncertainty and to the uncertainty of the frame's row time
    (`scale_sigma`): the tolerance's floor, and with a single disc the band the camera file's
    row time leaves. Evidence of modulation, all needed (below them the light is a lamp, a
    window, a reflection): min_contrast, the stripes' depth (the fundamental's amplitude over the
    envelope); min_explained, the share of the profile the sinusoid explains; min_peak_ratio, how
    far the spectral peak stands above the disc's own noise floor (`peak_to_floor`). min_score:
    the decision threshold.
    """

    replaces_physics = False

    def __init__(self, room: Room, rel_tolerance: float = 0.01, min_contrast: float = 0.12,
                 min_explained: float = 0.2, min_score: float = 0.6, none_sigmas: float = 3.0,
                 min_peak_ratio: float = MIN_PEAK_RATIO):
        self.room = room
        self.freqs = room.frequencies
        self.band = frequency_band(room)
        self.rel_tolerance = rel_tolerance
        self.min_contrast = min_contrast
        self.min_explained = min_explained
        self.min_peak_ratio = min_peak_ratio
        self.min_score = min_score
        self.none_likelihood = math.exp(-0.5 * none_sigmas ** 2)
        # an isolated LED's score, like / (like + none), reaches min_score out to this many sigmas
        self.max_sigmas = math.sqrt(max(none_sigmas ** 2 - 2 * math.log(min_score / (1 - min_score)), 0.0))

    def estimate(self, profile: RowProfile, candidates: int = 3) -> FrequencyEstimate | None:
        """The blink frequency with the profile's (the camera file's) row time (`candidates`:
        see estimate_frequency)."""
        return estimate_frequency(profile, *self.band, candidates=candidates)

    def modulated(self, est: FrequencyEstimate) -> bool:
        """Evidence that the light blinks: deep stripes, a sinusoid that explains them, and a
        spectral peak well above the disc's own noise floor."""
        return (est.amplitude >= self.min_contrast and est.explained >= self.min_explained
                and est.peak_ratio >= self.min_peak_ratio)

    def unmodulated_reason(self, est: FrequencyEstimate) -> str:
        return (f"not modulated: peak {est.peak_ratio:.0f}× its noise floor (needs {self.min_peak_ratio:g}×), "
                f"depth {100 * est.amplitude:.0f} % (needs {100 * self.min_contrast:.0f} %), "
                f"fit {est.explained:.2f} (needs {self.min_explained:.2f})")

    def decode(self, profile: RowProfile, scale: float = 1.0,
               estimate: FrequencyEstimate | None = None, scale_sigma: float = 0.0) -> Decoded:
        """ID of one luminaire; `scale` is the frame's row time over the file's (common_scale)
        and `scale_sigma` its relative uncertainty (`scale_sigma`), `estimate` the profile's
        frequency when already measured."""
        est = estimate if estimate is not None else self.estimate(profile)
        if est is not None and scale != 1.0:
            est = replace(est, frequency_hz=est.frequency_hz / scale, sigma_hz=est.sigma_hz / scale)
        empty = np.zeros(len(self.freqs))
        if est is None:
            # No measurement is no evidence either way: a uniform score over the room's LEDs, so
            # that a voting classifier decides alone, while the decoder by itself still rejects.
            uniform = np.full(len(self.freqs), 1.0 / len(self.freqs))
            return Decoded(None, uniform, -1, "too few rows to measure stripes")
        if not self.modulated(est):
            return Decoded(est, empty, -1, self.unmodulated_reason(est))
        scores = self.match(est, scale_sigma)
        best = int(np.argmax(scores))
        if scores[best] < self.min_score:
            # The sinusoid fit can be pulled off by an envelope it models badly (a blooming core,
            # few stripes); a plain Hann-windowed spectrum is a second, independent reading.
            second = hann_frequency(profile, *self.band)
            if second is not None and second.peak_ratio >= self.min_peak_ratio:
                second = replace(second, frequency_hz=second.frequency_hz / scale, sigma_hz=second.sigma_hz / scale)
                alt = self.match(second, scale_sigma)
                if alt.max() >= self.min_score:
                    return Decoded(second, alt, int(np.argmax(alt)))
            return Decoded(est, scores, -1, self.off_reason(est, scale_sigma, scores[best]))
        return Decoded(est, scores, best)

    def tolerance_hz(self, est: FrequencyEstimate, scale_sigma: float = 0.0) -> np.ndarray:
        """Per room LED, the 1-sigma band its frequency may be read within: the estimate's own
        sigma, the frame's row-time uncertainty and the LED's drift, in quadrature."""
        return np.sqrt(est.sigma_hz ** 2 + ((self.rel_tolerance ** 2 + scale_sigma ** 2) * self.freqs ** 2))

    def match(self, est: FrequencyEstimate, scale_sigma: float = 0.0) -> np.ndarray:
        """Posterior-like score per room LED, with a "none of them" hypothesis at `none_sigmas`."""
        sigma = self.tolerance_hz(est, scale_sigma)
        like = np.exp(-0.5 * ((est.frequency_hz - self.freqs) / sigma) ** 2)
        return like / (like.sum() + self.none_likelihood)

    def off_reason(self, est: FrequencyEstimate, scale_sigma: float, best_score: float) -> str:
        """Why a modulated light is none of the room's LEDs: how far it is off the nearest, in
        per cent and in sigmas, against the limit."""
        sigma = self.tolerance_hz(est, scale_sigma)
        z = np.abs(est.frequency_hz - self.freqs) / sigma
        k = int(np.argmin(z))
        off = 100 * (est.frequency_hz - self.freqs[k]) / self.freqs[k]
        return (f"{est.frequency_hz:.0f} Hz matches no LED of the room: {off:+.1f} % off {self.room.leds[k].id} "
                f"({self.freqs[k]:.0f} Hz), {z[k]:.1f} sigma of {sigma[k]:.0f} Hz (its own ±{est.sigma_hz:.0f} Hz, "
                f"the frame's row time ±{100 * scale_sigma:.1f} %, drift {100 * self.rel_tolerance:.0f} %; "
                f"the limit {self.max_sigmas:.1f} sigma, best score {best_score:.2f})")

    def scores(self, crop: np.ndarray, profile: RowProfile,
               crop_row_time_s: float | None = None) -> np.ndarray:
        return self.decode(profile).scores

    def common_scale(self, estimates: list[FrequencyEstimate | None], bound: float = 0.10,
                     tie_nats: float = 2.0) -> float:
        """The factor t_frame / t_file that best names all of a frame's luminaires at once.

        Each measured frequency is the true one times the factor. Candidates are the factors
        that match some luminaire exactly to some LED (within +-bound) and 1; each is scored by
        the joint log-likelihood of the best ID of every modulated luminaire (the "none"
        hypothesis capping what one bad luminaire costs), then refined by weighted least squares
        over its matches. Fewer than two modulated luminaires, or rivals within `tie_nats` of the
        best, keep the file's row time (1, or the rival nearest 1). Returns the factor.
        """
        usable = [e for e in estimates if e is not None and self.modulated(e)]
        if len(usable) < 2:
            return 1.0
        f = np.array([e.frequency_hz for e in usable])
        sig = np.array([e.sigma_hz for e in usable])
        # The usual case first: the file's row time names every luminaire well (within 2 sigma).
        k1 = np.array([1.0])
        for _ in range(3):
            k1 = self._refine_scales(k1, f, sig, bound)
        _, named1 = self._scale_loglik(k1, f, sig)
        if np.all(named1 >= 0) and self._all_close(k1[0], f, sig, named1[0]):
            return float(k1[0])
        ratios = (f[:, None] / self.freqs[None, :]).ravel()
        k = np.unique(np.round(np.concatenate([[1.0], ratios[np.abs(ratios - 1) <= bound]]), 5))
        for _ in range(3):                     # each candidate refined on the IDs it gives
            k = np.unique(np.round(self._refine_scales(k, f, sig, bound), 7))
        loglik, named = self._scale_loglik(k, f, sig)
        near = loglik >= loglik.max() - tie_nats
        if len({tuple(row) for row in named[near]}) > 1:   # two namings fit about as well
            return float(k[near][np.argmin(np.abs(k[near] - 1))])
        return float(k[np.argmax(loglik)])

    def scale_sigma(self, estimates: list[FrequencyEstimate | None], scale: float) -> float:
        """The relative uncertainty of the frame's row time `scale` (common_scale): the weighted
        least-squares sigma of the factor over the luminaires it names. 0 where fewer than two name
        it: the file's row time stands, within rel_tolerance."""
        usable = [e for e in estimates if e is not None and self.modulated(e)]
        if len(usable) < 2:
            return 0.0
        f = np.array([e.frequency_hz for e in usable])
        sig = np.array([e.sigma_hz for e in usable])
        named = self._scale_loglik(np.array([scale]), f, sig)[1][0]
        sel = named >= 0
        if np.count_nonzero(sel) < 2:
            return 0.0
        target = self.freqs[named[sel]]
        weights = (target / np.hypot(sig[sel], self.rel_tolerance * f[sel])) ** 2
        return float(1.0 / math.sqrt(weights.sum()))

    def _scale_loglik(self, k: np.ndarray, f: np.ndarray, sig: np.ndarray):
        """Per candidate factor (K,): joint log-likelihood, and the ID index (or -1) per luminaire.
        Only the two table frequencies either side of each corrected frequency can be the best."""
        order = np.argsort(self.freqs)
        table = self.freqs[order]
        corrected = f[None, :] / k[:, None]
        hi = np.clip(np.searchsorted(table, corrected), 1, len(table) - 1) if len(table) > 1 \
            else np.zeros(corrected.shape, int)
        pair = np.stack([np.maximum(hi - 1, 0), hi], axis=2)                # (K, n, 2)
        near = table[pair]
        sigma = np.hypot(sig[None, :, None] / k[:, None, None], self.rel_tolerance * near)
        z = (corrected[:, :, None] - near) / sigma
        pick = np.argmin(np.abs(z), axis=2)
        zbest = np.take_along_axis(z, pick[:, :, None], axis=2)[:, :, 0]
        top = np.exp(-0.5 * zbest ** 2)
        index = order[np.take_along_axis(pair, pick[:, :, None], axis=2)[:, :, 0]]
        named = np.where(top > self.none_likelihood, index, -1)
        return np.log(np.maximum(top, self.none_likelihood)).sum(axis=1), named

    def _all_close(self, k: float, f: np.ndarray, sig: np.ndarray, named: np.ndarray) -> bool:
        target = self.freqs[named]
        sigma = np.hypot(sig / k, self.rel_tolerance * target)
        return bool(np.all(np.abs(f / k - target) <= 2.0 * sigma))

    def _refine_scales(self, k: np.ndarray, f: np.ndarray, sig: np.ndarray, bound: float) -> np.ndarray:
        """Each factor re-fitted by weighted least squares over the luminaires it names (kept
        where it names fewer than two)."""
        _, named = self._scale_loglik(k, f, sig)
        sel = named >= 0
        target = self.freqs[np.maximum(named, 0)]
        w = np.where(sel, (target / np.hypot(sig, self.rel_tolerance * f)[None, :]) ** 2, 0.0)
        fitted = (w * f[None, :] / target).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
        return np.where(sel.sum(axis=1) >= 2, np.clip(fitted, 1 - bound, 1 + bound), k)


def combine_scores(physics: np.ndarray, learned: np.ndarray) -> np.ndarray:
    """Vote of two classifiers: product of their scores, renormalised with the none mass kept.
    All-zero physics ("not modulated") vetoes; uniform physics ("could not measure") defers."""
    none_p = max(1.0 - float(physics.sum()), 1e-6)
    none_l = max(1.0 - float(learned.sum()), 1e-6)
    joint = physics * learned
    return joint / (joint.sum() + none_p * none_l)


def vote(decoded: "Decoded | None", learned: np.ndarray) -> np.ndarray:
    """The decoder's and a classifier's vote on one luminaire. A decoder without evidence (no
    disc to measure, too few rows: `decoded` None or abstaining) abstains and the classifier's
    scores stand alone; otherwise `combine_scores`, where a measured "not modulated" still vetoes."""
    if decoded is None or decoded.abstains:
        return np.asarray(learned, np.float64)
    return combine_scores(decoded.scores, learned)
