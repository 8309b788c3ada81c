"""The sensors: what a controller is allowed to know of the plant.

A ``Measurement`` is made from the plant's true wheel angles and rates, the sensors'
white noise (drawn from the run's one ``numpy.random.Generator``), the angle
encoders' resolution and the dropout windows.
Arrays have the wheel axis last.
"""

from __future__ import annotations

import numpy as np

from .control_types import Measurement
from .model import SensorNoise


def measure(
    t: float,
    angle: np.ndarray,
    rate: np.ndarray,
    sensed: np.ndarray,
    noise: SensorNoise,
    rng: np.random.Generator,
    quantization: np.ndarray,
) -> Measurement:
    """The measurement at the start of the period at ``t``.

    Parameters
    ----------
    t : float
        s.
    angle, rate : (N,) ndarray
        True steering angles (rad) and rates (rad/s).
    sensed : (N,) ndarray of bool
        False where no measurement arrives (dropout); those entries are NaN.
    noise : SensorNoise
        1-sigma white noise of angle and rate.
    rng : numpy.random.Generator
        Draws ``N`` angle deviates, then ``N`` rate deviates, every period.
    quantization : (N,) ndarray
        Resolution of each angle sensor, rad (0: none); the noisy angle is rounded
        to the nearest multiple of it, as an encoder reports a noisy signal.

    Returns
    -------
    Measurement
    """
    n = angle.shape[-1]
    measured_angle = angle + noise.angle_noise * rng.standard_normal(n)
    measured_rate = rate + noise.rate_noise * rng.standard_normal(n)
    if quantization.any():
        step = np.where(quantization > 0.0, quantization, 1.0)
        measured_angle = np.where(
            quantization > 0.0, np.round(measured_angle / step) * step, measured_angle
        )
    if not sensed.all():
        measured_angle = np.where(sensed, measured_angle, np.nan)
        measured_rate = np.where(sensed, measured_rate, np.nan)
    return Measurement(t, measured_angle, measured_rate)
