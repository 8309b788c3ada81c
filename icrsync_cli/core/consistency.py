"""Consistency of the ICR filter in the closed loop: NEES and NIS over Monte Carlo runs.

A run is simulated with a controller that tracks the ICR (``sm`` or ``to``); every
period the estimate and its covariance, the NIS and its degrees of freedom and the
normalized angle innovations are taken from the controller's tracker, and the true
state is fitted to the plant's true angles and rates with the filter's own
measurement model (``true_state``). The statistics are then plain functions of those
stacked arrays (``estimation.nees``, ``estimation.chi2_band``); ``docs/results.md``
("Tracking in the loop") says how the bands are formed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .estimation import chi2_band, nees
from .model import Rover, Sequence
from .registry import make_controller
from .simulation import simulate


@dataclass(frozen=True)
class RunConsistency:
    """One run's filter statistics, one row per period after the first.

    Attributes
    ----------
    error : (K, 4) ndarray
        True state minus estimate, chart units.
    P : (K, 4, 4) ndarray
        The estimate's covariance.
    nis : (K,) ndarray
        ``yᵀ S⁻¹ y`` of each update.
    dof : (K,) ndarray of int
        Rows each update used.
    innovation : (K, N) ndarray
        Prior angle innovations squared over their variance (NaN where missing).
    """

    error: np.ndarray
    P: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    innovation: np.ndarray


def true_state(
    positions: np.ndarray,
    angle: np.ndarray,
    rate: np.ndarray,
    offset: np.ndarray,
    chart: str,
    near: np.ndarray,
) -> np.ndarray:
    """The chart state that explains the true wheel state under the filter's model.

    ``q`` is the ICR fitted to the true angles less the angle offset, ``q̇`` the
    least-squares velocity of the true rates less the rate offset (docs/theory.md §9).

    Parameters
    ----------
    positions : (N, 2) ndarray
    angle, rate : (N,) ndarray
        True angles (rad) and rates (rad/s).
    offset : (2N,) ndarray
        The model offset of the update (``IcrTracker.offset``).
    chart : str
    near : (2,) ndarray
        The chart representative to pick (the estimate).

    Returns
    -------
    ndarray, shape (4,)
    """
    N = positions.shape[0]
    n = kin.fit_icr(positions, angle - offset[:N])
    q = kin.q_from_n(n, chart, near=near)
    J = kin.jacobian(positions, q, chart)
    qdot = np.linalg.lstsq(J, rate - offset[N:], rcond=None)[0]
    return np.concatenate([q, qdot])


class _Recorder:
    """Delegates to a controller and keeps its tracker's view of every period."""

    def __init__(self, controller) -> None:
        self.inner = controller
        self.name = controller.name
        self.rows: list[tuple] = []

    def reset(self, initial_angles, target) -> None:
        self.inner.reset(initial_angles, target)

    def set_target(self, target) -> None:
        self.inner.set_target(target)

    def step(self, measurement):
        tracker = self.inner.tracker
        offset = tracker.offset
        command = self.inner.step(measurement)
        if command.estimate is not None:
            ekf = tracker.ekf
            e = command.estimate
            self.rows.append(
                (
                    np.concatenate([e.q, e.qdot]),
                    command.estimate_cov,
                    ekf.nis,
                    ekf.dof,
                    offset,
                    tracker.normalized_innovation.copy(),
                )
            )
        else:
            self.rows.append(None)
        return command


def run_consistency(
    rover: Rover,
    sequence: Sequence,
    controller: str,
    rng: np.random.Generator,
    believed: Rover | None = None,
    **options,
) -> RunConsistency:
    """Simulate one run and collect its filter statistics (``RunConsistency``).

    ``believed`` is the rover the controller is built for (default ``rover``): a
    different sensor noise there makes the filter's model wrong. ``options`` go to
    the controller (``registry.make_controller``).
    """
    model = rover if believed is None else believed
    recorder = _Recorder(make_controller(controller, model, sequence.mode, **options))
    result = simulate(rover, sequence, recorder, rng, keep_records=True)
    chart = kin.chart_for_mode(sequence.mode)
    P = rover.positions
    rows = []
    for k in range(1, len(result.records)):
        row = recorder.rows[k]
        if row is None:
            continue
        x, cov, nis, dof, offset, innovation = row
        before = result.records[k - 1]  # the plant at the start of period k
        truth = true_state(P, before.actual_angle, before.actual_rate, offset, chart, x[:2])
        rows.append((truth - x, cov, nis, dof, innovation))
    return RunConsistency(
        error=np.array([r[0] for r in rows]),
        P=np.array([r[1] for r in rows]),
        nis=np.array([r[2] for r in rows]),
        dof=np.array([r[3] for r in rows], dtype=int),
        innovation=np.array([r[4] for r in rows]),
    )


#: Random degrees of freedom of the filter's state in the loop on an ideal plant. The
#: drives execute their ramps exactly, so the true wheel rates are known and the true
#: ``q̇`` is a function of the true ``q``: of ``[q, q̇]`` only the chart point ``q``
#: (2 components) is random (``docs/results.md``, "Tracking in the loop").
IDEAL_PLANT_DOF = 2


def monte_carlo(
    runs: list[RunConsistency], p: float = 0.95, random_dof: int = IDEAL_PLANT_DOF
) -> dict:
    """NEES, NIS and gate statistics over runs of the same sequence, with their bands.

    * ``nees``: ``ε = eᵀ P⁻¹ e`` of the whole state ``[q, q̇]``, averaged over runs at
      each period, then over time. It splits exactly (Schur complement of ``P_qq``)
      into ``ε_q = e_qᵀ P_qq⁻¹ e_q`` (``nees_position``) and the part of the rate
      error the position error does not explain (``nees_rate_given_position``,
      ``ε - ε_q``). It is judged with ``random_dof``, the number of random
      components of the true state (``IDEAL_PLANT_DOF``): ``band`` is that of the
      average of ``len(runs)`` chi-square(``random_dof``) draws, i.e. a run's time
      average counts as one draw (its errors are correlated over the run); ``inside``
      is the fraction of periods whose run average lies in the band.
    * ``nees_position``: ``ε_q`` with its 2-dof band, the same way.
    * ``nees_rate_given_position``: its mean; ``bound`` is the upper end of the
      2-dof band: the rate part of ``P`` bounds an error that is not random only if
      the mean stays below it (it does not when the plant's rates differ from the
      drives' ramps).
    * ``nis``: per run, the NIS summed over time over the dof summed (white
      innovations: every sample counts); ``band`` is the per-run band of the run
      with the fewest dof, ``inside`` the fraction of runs in their own band, and
      ``mean`` the average over runs.
    * ``gate``: the fraction of 10-period windows of one wheel whose summed
      normalized innovation exceeds the chi-square 1 - alpha quantile, for
      alpha = 0.01 and 0.001 (what the fault gate's false-alarm rate would be at
      those levels).
    """
    K = min(len(r.nis) for r in runs)
    R = len(runs)
    out = {"runs": R, "periods": K}
    full = np.array([nees(r.error[:K], 0.0, r.P[:K]) for r in runs])
    position = np.array([nees(r.error[:K, :2], 0.0, r.P[:K, :2, :2]) for r in runs])
    for key, eps, dof in (("nees", full, random_dof), ("nees_position", position, 2)):
        avg = eps.mean(axis=0)
        lo, hi = chi2_band(dof, R, p)
        out[key] = {
            "mean": float(avg.mean()),
            "dof": dof,
            "band": [lo, hi],
            "inside": float(np.mean((avg >= lo) & (avg <= hi))),
        }
    out["nees_rate_given_position"] = {
        "mean": float((full - position).mean()),
        "bound": chi2_band(2, R, p)[1],
    }
    out["nis"] = _nis(runs, p)
    out["gate"] = _gate_rates(runs)
    return out


def _nis(runs: list[RunConsistency], p: float) -> dict:
    """Per-run and pooled time-averaged NIS with their chi-square bands."""
    # An update followed by a re-initialization reports no NIS (dof 0).
    runs_nis = [np.where(r.dof > 0, r.nis, 0.0) for r in runs]
    per_run = np.array([n.sum() / r.dof.sum() for n, r in zip(runs_nis, runs, strict=True)])
    bands = [chi2_band(int(r.dof.sum()), 1, p) for r in runs]
    bands = [(lo / r.dof.sum(), hi / r.dof.sum()) for (lo, hi), r in zip(bands, runs, strict=True)]
    inside = np.mean([lo <= v <= hi for v, (lo, hi) in zip(per_run, bands, strict=True)])
    fewest = int(np.argmin([r.dof.sum() for r in runs]))
    total = sum(r.dof.sum() for r in runs)
    pooled = chi2_band(int(total), 1, p)
    return {
        "mean": float(per_run.mean()),
        "band": list(bands[fewest]),
        "inside": float(inside),
        "pooled": float(sum(n.sum() for n in runs_nis) / total),
        "pooled_band": [pooled[0] / total, pooled[1] / total],
    }


def _gate_rates(runs: list[RunConsistency], window: int = 10) -> dict:
    """Fraction of full windows whose summed normalized innovation passes each gate."""
    from scipy.stats import chi2

    sums = []
    for r in runs:
        x = r.innovation
        K = x.shape[0] // window * window
        blocks = x[:K].reshape(-1, window, x.shape[1])
        full = np.all(np.isfinite(blocks), axis=1)
        sums.append(np.where(full, np.nansum(blocks, axis=1), np.nan).ravel())
    s = np.concatenate(sums)
    s = s[np.isfinite(s)]
    return {
        "windows": int(s.size),
        **{f"alpha_{a:g}": float(np.mean(s > chi2.ppf(1.0 - a, window))) for a in (0.01, 0.001)},
    }
