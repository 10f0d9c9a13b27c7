"""Filters from per-frame detections to position and velocity at any time.

Two filters behind one interface (``update(t, z)`` at a frame with a
detection, ``estimate(t)`` at any later time):

- :class:`ConstantVelocityKalman`: per axis, state ``[p, v]`` with white
  acceleration noise. For a target moving at constant velocity it has no
  steady-state lag, and ``estimate`` extrapolates the last update to the
  asked time, which also removes a known latency. Under acceleration ``a``
  it settles to a constant lag; with the default noise (q = 0.001 m^2/s^3)
  that is ``0.0067 s^2 * a`` at 30 Hz and ``0.0080 s^2 * a`` at 15 Hz
  (measured; 0.3 mm at 0.05 m/s^2, 7 um for fig11's circling object at
  0.0011 m/s^2), and 1.5 mm detections come out at ~0.85 mm (30 Hz).
- :class:`GaussianSmoother`: the paper's Gaussian smoothing. The position is
  the mean of the last detections weighted by a causal half-Gaussian of
  ``sigma`` frames; the velocity is the weighted least-squares slope. It is
  not extrapolated, so it lags a moving item by the kernel's mean age,
  ``lag = sum(w_k k) / sum(w_k) / fps`` (``gaussian_lag_s``): 0.91 frames
  for the default sigma = 1.5 frames over 6 (30 ms at 30 Hz, 61 ms at
  15 Hz), plus the latency.

Both hold on a missed detection: the estimate coasts on its velocity for at
most ``max_coast_s`` and then stays where it is with zero velocity. Nothing
here can produce a NaN from finite detections.
"""

import numpy as np


def gaussian_weights(sigma_frames: float, window: int) -> np.ndarray:
    """Causal half-Gaussian weights, newest first (``w[0]`` for the latest frame)."""
    k = np.arange(window, dtype=float)
    return np.exp(-0.5 * (k / sigma_frames) ** 2)


def gaussian_lag_s(sigma_frames: float, window: int, frame_rate_hz: float) -> float:
    """Lag (s) of the Gaussian smoother on a ramp: its kernel's mean age."""
    w = gaussian_weights(sigma_frames, window)
    return float(np.sum(w * np.arange(window)) / np.sum(w) / frame_rate_hz)


class ConstantVelocityKalman:
    """Constant-velocity Kalman filter on ``dim`` independent axes.

    Args:
        dim: number of axes (2 for a planar position, 1 for an attitude).
        accel_psd: spectral density of the white acceleration (units^2/s^3).
        meas_std: standard deviation of a measured position (units).
        max_coast_s: a missed item coasts at most this long, then holds.
        init_speed_std: prior spread of the velocity at the first detection.
    """

    def __init__(self, dim, accel_psd, meas_std, max_coast_s, init_speed_std=0.3):
        self._q = float(accel_psd)
        self._r = float(meas_std) ** 2
        self._v0 = float(init_speed_std) ** 2
        self.max_coast_s = float(max_coast_s)
        self.dim = dim
        self.t = None  # time of the last update
        self.p = np.zeros(dim)
        self.v = np.zeros(dim)
        self.P = np.zeros((2, 2))  # shared by the axes: same noise, same updates

    def update(self, t: float, z) -> None:
        z = np.asarray(z, dtype=float)
        if self.t is None:
            self.t, self.p, self.v = t, z.copy(), np.zeros(self.dim)
            self.P = np.diag([self._r, self._v0])
            return
        dt = max(0.0, t - self.t)
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self._q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        p, v = self.p + dt * self.v, self.v
        P = F @ self.P @ F.T + Q
        S = P[0, 0] + self._r
        K = P[:, 0] / S
        innovation = z - p
        self.p = p + K[0] * innovation
        self.v = v + K[1] * innovation
        self.P = P - np.outer(K, P[0, :])
        self.t = t

    def estimate(self, t: float):
        """``(p, v)`` at time ``t`` from the last update (coasting, then holding)."""
        if self.t is None:
            return None
        tau = t - self.t
        if tau <= self.max_coast_s:
            return self.p + max(0.0, tau) * self.v, self.v.copy()
        return self.p + self.max_coast_s * self.v, np.zeros(self.dim)

    def position_std(self) -> float:
        return float(np.sqrt(max(self.P[0, 0], 0.0)))


class GaussianSmoother:
    """The paper's Gaussian smoothing of the last ``window`` detections.

    Args:
        dim: number of axes.
        sigma_frames: kernel width in frames.
        window: detections kept.
        frame_rate_hz: the camera's frame rate (converts ages to frames).
        max_coast_s: the velocity is reported for at most this long after the
            last detection, then zero; the position is never extrapolated.
    """

    def __init__(self, dim, sigma_frames, window, frame_rate_hz, max_coast_s):
        self.dim = dim
        self._sigma = float(sigma_frames)
        self._window = int(window)
        self._fps = float(frame_rate_hz)
        self.max_coast_s = float(max_coast_s)
        self._times: list[float] = []
        self._values: list[np.ndarray] = []
        self.t = None
        self.p = np.zeros(dim)
        self.v = np.zeros(dim)

    def update(self, t: float, z) -> None:
        self._times.append(float(t))
        self._values.append(np.asarray(z, dtype=float).copy())
        del self._times[: -self._window]
        del self._values[: -self._window]
        ages = (t - np.asarray(self._times)) * self._fps  # in frames, newest 0
        w = np.exp(-0.5 * (ages / self._sigma) ** 2)
        Z = np.asarray(self._values)
        self.p = w @ Z / np.sum(w)
        if len(Z) >= 2:
            tt = np.asarray(self._times) - t
            tm = w @ tt / np.sum(w)
            den = w @ (tt - tm) ** 2
            self.v = (w * (tt - tm)) @ (Z - self.p) / den if den > 1e-12 else np.zeros(self.dim)
        else:
            self.v = np.zeros(self.dim)
        self.t = t

    def estimate(self, t: float):
        if self.t is None:
            return None
        v = self.v.copy() if t - self.t <= self.max_coast_s else np.zeros(self.dim)
        return self.p.copy(), v


def make_filter(camera, dim: int, *, meas_std=None, accel_psd=None):
    """The scenario's filter for one item of ``dim`` axes.

    Args:
        camera: the ``Camera`` parameters.
        dim: number of axes.
        meas_std, accel_psd: override the Kalman noises (e.g. for an attitude, in rad).
    """
    if camera.filter == "kalman":
        return ConstantVelocityKalman(
            dim,
            camera.kalman_accel_psd_m2_s3 if accel_psd is None else accel_psd,
            camera.measurement_std_m if meas_std is None else meas_std,
            camera.max_coast_s,
        )
    return GaussianSmoother(
        dim,
        camera.gaussian_sigma_frames,
        camera.gaussian_window_frames,
        camera.frame_rate_hz,
        camera.max_coast_s,
    )
