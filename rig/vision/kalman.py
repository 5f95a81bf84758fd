"""Constant-velocity Kalman filter for a stream of positions (the thesis's future work).

State: position and velocity in the room (6 values). Each fix is a measurement of position with
its own covariance (the fix's, rig.vision.uncertainty) or a fixed standard deviation; between
fixes the velocity is assumed constant up to white acceleration noise. A fix further than `gate_sigmas` from the prediction is reported as rejected and does not
update the state, so one bad frame cannot drag the track. Off by default in the Locator.
"""

from __future__ import annotations

import numpy as np


class ConstantVelocityFilter:
    def __init__(self, accel_sigma: float = 0.5, measurement_sigma_m: float = 0.01, gate_sigmas: float = 5.0,
                 restart_after: int = 3):
        self.accel_sigma = accel_sigma
        self.measurement_sigma_m = measurement_sigma_m
        self.gate_sigmas = gate_sigmas
        self.restart_after = restart_after
        self.rejected_in_a_row = 0
        self.state: np.ndarray | None = None
        self.cov: np.ndarray | None = None
        self.time_s: float | None = None

    def reset(self) -> None:
        self.state = self.cov = self.time_s = None
        self.rejected_in_a_row = 0

    def update(self, position_m, time_s: float, measurement_cov=None) -> tuple[np.ndarray, bool]:
        """Fold in one fix; returns (filtered position, whether the fix was accepted).
        measurement_cov: the fix's own 3x3 position covariance, else measurement_sigma_m."""
        z = np.asarray(position_m, np.float64)
        r = np.eye(3) * self.measurement_sigma_m ** 2 if measurement_cov is None else \
            np.asarray(measurement_cov, np.float64)[:3, :3]
        if self.state is None:
            self.state = np.concatenate([z, np.zeros(3)])
            self.cov = np.zeros((6, 6))
            self.cov[:3, :3] = r
            self.cov[3:, 3:] = np.eye(3)
            self.time_s = time_s
            return z.copy(), True
        self.predict(time_s)
        h = np.hstack([np.eye(3), np.zeros((3, 3))])
        innovation = z - h @ self.state
        s = h @ self.cov @ h.T + r
        if float(innovation @ np.linalg.solve(s, innovation)) > self.gate_sigmas ** 2:
            self.rejected_in_a_row += 1
            if self.rejected_in_a_row >= self.restart_after:
                self.reset()
                return self.update(z, time_s, measurement_cov)
            return self.state[:3].copy(), False
        self.rejected_in_a_row = 0
        gain = self.cov @ h.T @ np.linalg.inv(s)
        self.state = self.state + gain @ innovation
        self.cov = (np.eye(6) - gain @ h) @ self.cov
        return self.state[:3].copy(), True

    def predict(self, time_s: float) -> np.ndarray:
        dt = max(time_s - self.time_s, 0.0)
        f = np.eye(6)
        f[:3, 3:] = np.eye(3) * dt
        q = self.accel_sigma ** 2 * np.block([[np.eye(3) * dt ** 4 / 4, np.eye(3) * dt ** 3 / 2],
                                              [np.eye(3) * dt ** 3 / 2, np.eye(3) * dt ** 2]])
        self.state = f @ self.state
        self.cov = f @ self.cov @ f.T + q
        self.time_s = time_s
        return self.state[:3].copy()


def apply_filter(stream_filter: ConstantVelocityFilter, result, timestamp_s: float | None) -> None:
    """Fold a fix (a rig.vision.results.LocateResult) into the stream filter: its position becomes
    the filtered one, or the fix is refused when it jumps from the track. Used by the Locator with
    `kalman=True`, and by batches and the track loop, which filter in frame order themselves."""
    if not result.ok:
        return
    t = timestamp_s if timestamp_s is not None else (stream_filter.time_s or 0.0) + 1.0
    filtered, accepted = stream_filter.update(result.position_m, t, result.covariance)
    if accepted:
        result.position_m = tuple(float(v) for v in filtered)
    else:
        result.ok, result.reason = False, "fix rejected by the stream filter (jump from the track)"
