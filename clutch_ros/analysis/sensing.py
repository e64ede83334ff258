"""Estimation errors of a launch whose trace holds the estimator's estimate (``estimated_*`` fields).

:func:`estimation_errors` gives, per state of :data:`~clutch_ros.core.trace.STATE_NAMES`,
the RMS of the estimate less the true state over the whole launch, during slip (before
lock-up) and after lock-up (from the lock-up time of
:func:`~clutch_ros.analysis.metrics.launch_metrics` on), and the shaft-torque RMS after
lock-up relative to the final reference r. ``clutch_ros analyze`` adds them to a bag's
metrics, and ``clutch_ros sim`` to a headless launch's, when there is an estimate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clutch_ros.core.trace import ESTIMATE_NAMES, STATE_NAMES, RunTrace

__all__ = ["PHASES", "estimation_errors", "has_estimate"]

PHASES = ("launch", "slip", "locked")
"""The spans of :func:`estimation_errors`: the whole launch, before lock-up, from lock-up on."""


def has_estimate(trace: RunTrace) -> bool:
    """Whether the trace holds an estimate at any sample."""
    return bool(np.isfinite(trace.estimated_engine_speed).any())


def _rms(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values ** 2))) if values.size else None


def estimation_errors(trace: RunTrace, lockup_time: float | None) -> dict[str, Any]:
    """``estimation_rms_<state>_<phase>`` (rad/s or Nm, ``None`` for an empty span) and
    ``estimation_ts_rms_locked_rel`` (the shaft-torque RMS after lock-up over the final r), and
    ``sensor_fault_<channel>_s`` for each fault the estimator reported (its detection time, s).

    ``lockup_time`` (s) splits slip from lock-up; ``None`` (no lock-up) puts the whole launch in slip.
    Empty when the trace holds no estimate.
    """
    if not has_estimate(trace):
        return {}
    time = trace.time
    locked = time >= lockup_time - 1e-12 if lockup_time is not None else np.zeros(time.size, dtype=bool)
    spans = {"launch": np.ones(time.size, dtype=bool), "slip": ~locked, "locked": locked}
    out: dict[str, Any] = {}
    for state, estimated in zip(STATE_NAMES, ESTIMATE_NAMES):
        error = getattr(trace, estimated) - getattr(trace, state)
        for phase in PHASES:
            out[f"estimation_rms_{state}_{phase}"] = _rms(error[spans[phase]])
    final_r = trace.reference[np.isfinite(trace.reference)]
    ts_locked = out["estimation_rms_shaft_torque_locked"]
    r = float(final_r[-1]) if final_r.size else math.nan
    out["estimation_ts_rms_locked_rel"] = ts_locked / abs(r) if ts_locked is not None and r else None
    for channel, t in sorted(dict(trace.metadata.get("fault_times") or {}).items()):
        out[f"sensor_fault_{channel}_s"] = float(t)
    return out
