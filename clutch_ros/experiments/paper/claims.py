"""Each claim of the paper, judged by a stated rule on the measured runs."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from clutch_ros.control.base import make_controller
from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.core.trace import RunTrace
from clutch_ros.experiments.paper.plan import (
    COMFORT_JERK,
    DISTURBANCE_MU,
    DISTURBANCE_TORQUE,
    FULL,
    LOW_MU,
    Run,
    RunResult,
)


# ---------------------------------------------------------------------------- evidence
@dataclasses.dataclass(frozen=True)
class Evidence:
    """The verdict on one claim, and the measured numbers behind it."""

    claim_id: str
    claim: str
    verdict: str
    rule: str
    evidence: str


SUPPORTED, CONTRADICTED, PARTLY, NOT_AVAILABLE, NOT_RUN, FAILED = (
    "supported", "contradicted", "partly supported", "not available in this build", "not run", "run failed")


def _f(value: Any, digits: int = 4) -> str:
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value)).lower()
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{float(value):.{digits}g}"


def _t(value: float | None) -> str:
    """A time in s, or "none" for a lock-up that did not happen."""
    return "none" if value is None else f"{value:.4g} s"


def _pct(value: float | None) -> str:
    return "null" if value is None else f"{100 * value:.3g} %"


class _Results:
    """Lookup of run results by key, with the reason a run is missing."""

    def __init__(self, results: Mapping[str, RunResult]) -> None:
        self.results = results

    def get(self, key: str) -> RunResult | None:
        result = self.results.get(key)
        return result if result is not None and result.ok else None

    def why_missing(self, key: str) -> str:
        result = self.results.get(key)
        if result is None:
            return f"run {key} not selected (--only)"
        return f"run {key}: {(result.error or '').split(' (', 1)[0]}"

    def missing_verdict(self, *keys: str) -> str:
        """The verdict of a claim whose runs ``keys`` did not all produce a trace (the first missing one decides)."""
        for key in keys:
            result = self.results.get(key)
            if result is None:
                return NOT_RUN
            if not result.ok:
                return NOT_AVAILABLE if (result.error or "").startswith(NOT_AVAILABLE) else FAILED
        return NOT_RUN


def _window(trace: RunTrace, start: float, stop: float) -> np.ndarray:
    return (trace.time >= start - 1e-9) & (trace.time <= stop + 1e-9)


def _first_time(trace: RunTrace, condition: np.ndarray) -> float | None:
    index = np.flatnonzero(condition)
    return float(trace.time[index[0]]) if index.size else None


def _mpc_config(run: Run) -> Any:
    """The :class:`~clutch_ros.mpc.problem.EmpcConfig` the MPC of ``run`` was built with."""
    from clutch_ros.mpc.problem import EmpcConfig

    names = {f.name for f in dataclasses.fields(EmpcConfig)}
    return EmpcConfig().replace(**{k: v for k, v in run.options if k in names})


def _mpc_stages(result: RunResult) -> dict[str, Any]:
    """The three stages of paper Fig. 4 measured on one MPC run.

    ``bound_rpm`` w_e,min; ``lowest_rpm`` the lowest engine speed before
    lock-up and ``reached_s`` when it first came within 2 % of the bound;
    ``rate_share`` the share of slip-phase samples in which the clutch demand
    rose by its full rate limit (``step_Nm`` per sample); ``torque_before`` and
    ``torque_after`` the mean engine torque (Nm) in the 0.2 s before and after
    lock-up (None without lock-up).
    """
    config = _mpc_config(result.run)
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    end = lock if lock is not None else float(trace.time[-1])
    slip_phase = trace.time < end - 1e-9
    bound = config.engine_speed_min
    step = float(config.step_max[0])
    moves = np.diff(trace.clutch_demand)[slip_phase[1:]]
    stages: dict[str, Any] = {
        "bound_rpm": bound / RPM,
        "lowest_rpm": float(np.min(trace.engine_speed[slip_phase])) / RPM if slip_phase.any() else None,
        "reached_s": _first_time(trace, slip_phase & (trace.engine_speed <= 1.02 * bound)),
        "step_Nm": step,
        "rate_share": float(np.mean(moves >= 0.99 * step)) if moves.size else None,
        "torque_before": None,
        "torque_after": None,
    }
    if lock is not None:
        stages["torque_before"] = float(np.mean(trace.engine_torque[_window(trace, lock - 0.2, lock)]))
        stages["torque_after"] = float(np.mean(trace.engine_torque[_window(trace, lock, lock + 0.2)]))
    return stages


def _stages_text(result: RunResult) -> str:
    s = _mpc_stages(result)
    reached = "never within 2 % of it" if s["reached_s"] is None else f"within 2 % of it from {_t(s['reached_s'])}"
    text = (f"w_e,min {s['bound_rpm']:.0f} rpm, lowest engine speed before lock-up {_f(s['lowest_rpm'])} rpm, "
            f"{reached}; clutch demand rising at its rate limit ({s['step_Nm']:g} Nm per sample) in "
            f"{_pct(s['rate_share'])} of the slip-phase samples")
    if s["torque_before"] is None:
        return text + "; no lock-up, so no stick stage"
    return text + (f"; engine torque {s['torque_before']:.1f} Nm in the 0.2 s before lock-up, "
                   f"{s['torque_after']:.1f} Nm in the 0.2 s after")


def _stages_verdict(result: RunResult) -> str:
    s = _mpc_stages(result)
    met = sum((s["reached_s"] is not None, s["rate_share"] is not None and s["rate_share"] >= 0.5,
               s["torque_before"] is not None and s["torque_after"] > s["torque_before"]))
    return SUPPORTED if met == 3 else PARTLY if met else CONTRADICTED


def _drop_after_launch_speed(trace: RunTrace) -> tuple[float | None, float, float | None]:
    """(time w_c first reaches w_launch, peak T_s before it, mean T_s over the 0.5 s after it)."""
    crossing = _first_time(trace, trace.clutch_speed >= trace.engine_launch_speed)
    if crossing is None:
        return None, float(np.max(trace.shaft_torque)), None
    before = float(np.max(trace.shaft_torque[trace.time < crossing]))
    after_window = _window(trace, crossing, crossing + 0.5)
    return crossing, before, float(np.mean(trace.shaft_torque[after_window]))


def _delay(trace: RunTrace, share: float = 0.5) -> float | None:
    """Time by which T_s reaches ``share`` of the final reference later than r does (s)."""
    level = share * float(trace.reference[-1])
    t_ref = _first_time(trace, trace.reference >= level)
    t_shaft = _first_time(trace, trace.shaft_torque >= level)
    return None if t_ref is None or t_shaft is None else t_shaft - t_ref


def _post_lock_decay(result: RunResult, share: float = 0.05) -> tuple[float | None, float | None, float | None]:
    """After lock-up: peak-to-peak of T_s - r in the first 0.3 s and in the last 0.3 s of the run (Nm),
    and the settling time (s after lock-up) from which |T_s - r| stays within ``share`` of the final r
    (None if it never settles)."""
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    if lock is None:
        return None, None, None
    error = trace.shaft_torque - trace.reference
    end = float(trace.time[-1])
    early = error[_window(trace, lock, min(lock + 0.3, end))]
    late = error[_window(trace, max(lock, end - 0.3), end)]
    after = trace.time >= lock - 1e-9
    outside = np.flatnonzero(after & (np.abs(error) > share * abs(float(trace.reference[-1]))))
    if outside.size == 0:
        settle: float | None = 0.0
    elif outside[-1] + 1 < len(trace):
        settle = float(trace.time[outside[-1] + 1]) - lock
    else:
        settle = None
    return float(np.ptp(early)), float(np.ptp(late)), settle


def _passive_settling(result: RunResult, share: float = 0.05) -> float | None:
    """Time (s) the locked driveline's own shaft damping would take to bring the first post-lock
    amplitude of T_s - r within ``share`` of the final r.

    The locked driveline's shaft mode has
    :math:`s^2 + b_s (1/J_{tot} + 1/J_v) s + k_s (1/J_{tot} + 1/J_v)`, so its
    envelope decays as :math:`e^{-\\zeta\\omega t}` with
    :math:`\\zeta\\omega = b_s (1/J_{tot} + 1/J_v) / 2`.
    """
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    if lock is None:
        return None
    p = result.run.plant
    decay = 0.5 * p.shaft_damping * (1.0 / p.locked_inertia + 1.0 / p.vehicle_inertia)
    after = trace.time >= lock - 1e-9
    amplitude = float(np.max(np.abs(trace.shaft_torque[after] - trace.reference[after])))
    band = share * abs(float(trace.reference[-1]))
    return math.log(amplitude / band) / decay if amplitude > band else 0.0


def _demand_at_limits(trace: RunTrace, plant: DrivelineParams) -> float:
    demand = trace.clutch_demand[trace.time >= 0.1]
    return float(np.mean((demand <= 0.0) | (demand >= plant.clutch_torque_max)))


def _launch_summary(res: _Results, key: str) -> str:
    result = res.get(key)
    assert result is not None and result.trace is not None
    m = result.metrics
    top = float(np.max(result.trace.engine_speed)) / RPM
    return (f"{key}: lock-up {_t(m['lockup_time_s'])}, max |jerk| {_f(m['max_abs_jerk_mps3'])} m/s^3, "
            f"post-lock min jerk {_f(m['post_lock_min_jerk_mps3'])} m/s^3, T_s tracking RMS "
            f"{_f(m['ts_tracking_rms_Nm'])} Nm ({_pct(m['ts_tracking_rms_rel'])} "
            f"of r after lock-up + 0.2 s), peak T_c {_f(m['max_clutch_torque_Nm'])} Nm, "
            f"engine {_f(m['min_engine_rpm'])} to {_f(top)} rpm (full-load curve ends at "
            f"{max(result.run.plant.engine_curve_speed) / RPM:.0f} rpm)")


def _smooth(m: Mapping[str, Any]) -> bool:
    rel = m["ts_tracking_rms_rel"]
    return (m["lockup_time_s"] is not None and m["max_abs_jerk_mps3"] <= COMFORT_JERK
            and rel is not None and rel <= 0.05)


ClaimFunction = Callable[[_Results, dict[str, Any]], tuple[str, str]]


def _claim_fig4_lockup(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    online = res.get("fig4_mpc_n2")
    side = ""
    if online is not None:
        side = f" Online MPC of the same problem (N=2): lock-up {_t(online.metrics['lockup_time_s'])}."
    for key in ("fig4_empc_n2_extended", "fig4_mpc_n2_extended"):
        extended = res.get(key)
        side += f" {key}: lock-up {_t(extended.metrics['lockup_time_s'])}." if extended is not None else ""
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "." + side
    if online is not None:
        d_speed, d_shaft, _ = _trace_difference(explicit, online)
        side += (f" Explicit against online N=2: max engine speed difference {_f(d_speed)} rpm, RMS T_s difference "
                 f"{_f(d_shaft)} Nm.")
    lock = explicit.metrics["lockup_time_s"]
    verdict = SUPPORTED if lock is not None and abs(lock - 0.8) <= 0.2 else CONTRADICTED
    return verdict, (f"explicit MPC N=2, reduced plant: lock-up {_t(lock)} within a {explicit.run.duration:g} s "
                     f"run.{side}")


def _claim_fig4_stages(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    online = res.get("fig4_mpc_n2")
    side = "" if online is None else f" Online MPC N=2: {_stages_text(online)}."
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "." + side
    return _stages_verdict(explicit), f"explicit MPC N=2: {_stages_text(explicit)}.{side}"


def _claim_fig4_regions(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2")
    trace = explicit.trace
    assert trace is not None
    used = np.unique(trace.controller_region[trace.controller_region >= 0])
    controller = make_controller("empc", DrivelineParams(), dict(explicit.run.options))
    partition = controller.partition  # type: ignore[attr-defined]
    total, laws = int(partition.nregions), int(partition.distinct_laws())
    verdict = SUPPORTED if used.size <= 0.1 * total else CONTRADICTED
    fallback = int(np.count_nonzero(trace.fallback))
    return verdict, (f"{used.size} distinct regions visited in {len(trace)} steps, of {total} regions "
                     f"({laws} distinct laws) in the partition; {fallback} steps outside it (fallback law)")


def _trace_difference(a: RunResult, b: RunResult) -> tuple[float, float, float]:
    """Max engine speed difference (rpm), RMS drive-shaft torque difference (Nm) and max |r| (Nm) of two runs."""
    ta, tb = a.trace, b.trace
    assert ta is not None and tb is not None
    n = min(len(ta), len(tb))
    d_speed = float(np.max(np.abs(ta.engine_speed[:n] - tb.engine_speed[:n]))) / RPM
    d_shaft = float(np.sqrt(np.mean((ta.shaft_torque[:n] - tb.shaft_torque[:n]) ** 2)))
    return d_speed, d_shaft, float(np.max(np.abs(ta.reference[:n])))


def _claim_fig4_horizon(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pairs = [("fig4_empc_n2", k) for k in res.results
             if k.startswith("fig4_empc_n") and k != "fig4_empc_n2" and not k.endswith(("_extended", "_paper"))]
    pairs += [("fig4_mpc_n2", k) for k in res.results
              if k.startswith("fig4_mpc_n") and k != "fig4_mpc_n2" and not k.endswith("_extended")]
    lines, verdicts = [], []
    for short, long in pairs:
        a, b = res.get(short), res.get(long)
        if a is None or b is None:
            lines.append(res.why_missing(short if a is None else long))
            continue
        d_speed, d_shaft, scale = _trace_difference(a, b)
        verdicts.append(d_speed <= 50.0 and d_shaft <= 0.05 * scale)
        lines.append(f"{short} vs {long}: lock-up {_t(a.metrics['lockup_time_s'])} vs "
                     f"{_t(b.metrics['lockup_time_s'])}, max engine speed difference {_f(d_speed)} rpm, "
                     f"RMS T_s difference {_f(d_shaft)} Nm ({_pct(d_shaft / scale if scale else None)} of max r)")
    if not verdicts:
        return res.missing_verdict(*(key for pair in pairs for key in pair)), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig5(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    keys = [k for k in ("fig5_pwlq", "fig5_pwlq_extended", "fig5_pwlq_paper_ct") if res.get(k) is not None]
    if not keys:
        return res.missing_verdict("fig5_pwlq"), res.why_missing("fig5_pwlq")
    smooth = [_smooth(res.get(k).metrics) for k in keys]  # type: ignore[union-attr]
    verdict = SUPPORTED if all(smooth) else CONTRADICTED if not any(smooth) else PARTLY
    return verdict, "; ".join(_launch_summary(res, k) for k in keys)


def _claim_fig6_earlier(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts = [], []
    for ours, other in (("fig5_pwlq", "fig6_pwlq"), ("fig5_pwlq_extended", "fig6_pwlq_extended"),
                        ("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct")):
        a, b = res.get(ours), res.get(other)
        if a is None or b is None:
            lines.append(res.why_missing(ours if a is None else other))
            continue
        la, lb = a.metrics["lockup_time_s"], b.metrics["lockup_time_s"]
        ja, jb = a.metrics["max_abs_jerk_mps3"], b.metrics["max_abs_jerk_mps3"]
        earlier = la is not None and lb is not None and lb < la
        verdicts.append(earlier and jb > ja)
        lines.append(f"{ours.removeprefix('fig5_')}: lock-up {_t(la)} at mu 0.2, "
                     f"{_t(lb)} at mu 0.4; max |jerk| {_f(ja)} vs {_f(jb)} m/s^3")
    if not verdicts:
        return res.missing_verdict("fig5_pwlq", "fig6_pwlq"), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig6_attenuated(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts = [], []
    for key in ("fig6_pwlq", "fig6_pwlq_extended", "fig6_pwlq_paper_ct"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        early, late, settle = _post_lock_decay(result)
        m = result.metrics
        if early is None:
            verdicts.append(False)
            lines.append(f"{key}: no lock-up within {result.run.duration:g} s")
            continue
        passive = _passive_settling(result)
        verdicts.append(settle is not None and passive is not None and settle <= 0.5 * passive)
        lines.append(f"{key}: peak-to-peak T_s - r {_f(early)} Nm in the 0.3 s after lock-up, {_f(late)} Nm in the "
                     f"last 0.3 s; within 5 % of r from {_t(settle)} after lock-up, where the shaft damping alone "
                     f"would take {_t(passive)}; "
                     f"RMS after lock-up + 0.2 s {_pct(m['ts_tracking_rms_rel'])} of r")
    if not verdicts:
        return res.missing_verdict("fig6_pwlq", "fig6_pwlq_paper_ct"), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_faster(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    lock = pi.metrics["lockup_time_s"]
    lines, verdicts = [f"PI lock-up {_t(lock)}"], []
    for key in ("fig5_pwlq", "fig5_pwlq_paper_ct"):
        other = res.get(key)
        if other is None:
            lines.append(res.why_missing(key))
            continue
        other_lock = other.metrics["lockup_time_s"]
        faster = lock is not None and (other_lock is None or lock < other_lock)
        verdicts.append(faster)
        lines.append(f"{key} lock-up {_t(other_lock)} (run of {other.run.duration:g} s)")
    verdict = SUPPORTED if verdicts and all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_engine(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    start = DrivelineParams().initial_engine_speed / RPM
    lines, verdicts = [], []
    dip_pi = start - pi.metrics["min_engine_rpm"]
    lines.append(f"engine from {start:.0f} rpm: PI lowest {_f(pi.metrics['min_engine_rpm'])} rpm "
                 f"(dip {_f(dip_pi)} rpm)")
    for key in ("fig5_pwlq", "fig5_pwlq_paper_ct"):
        other = res.get(key)
        if other is None:
            lines.append(res.why_missing(key))
            continue
        dip = start - other.metrics["min_engine_rpm"]
        verdicts.append(dip_pi < dip)
        lines.append(f"{key} lowest {_f(other.metrics['min_engine_rpm'])} rpm (dip {_f(dip)} rpm)")
    verdict = SUPPORTED if verdicts and all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_drop(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    trace = pi.trace
    assert trace is not None
    crossing, peak, after = _drop_after_launch_speed(trace)
    if crossing is None or after is None:
        return CONTRADICTED, f"w_c never reaches w_launch in {pi.run.duration:g} s; peak T_s {_f(peak)} Nm"
    drop = peak - after
    lines = [f"PI: w_c reaches w_launch ({_f(float(trace.engine_launch_speed[0]) / RPM)} rpm) at {_f(crossing)} s; "
             f"peak T_s before {_f(peak)} Nm, mean T_s over the 0.5 s after {_f(after)} Nm (drop {_f(drop)} Nm, "
             f"{_f(100 * drop / peak, 3)} % of the peak)"]
    ours = res.get("fig5_pwlq")
    if ours is not None and ours.trace is not None:
        lock = ours.metrics["lockup_time_s"]
        if lock is not None:
            t = ours.trace
            peak_o = float(np.max(t.shaft_torque[t.time < lock]))
            after_o = float(np.mean(t.shaft_torque[_window(t, lock, lock + 0.5)]))
            lines.append(f"pwlq at its lock-up {_t(lock)}: peak T_s before {_f(peak_o)} Nm, mean over the 0.5 s "
                         f"after {_f(after_o)} Nm")
    return (SUPPORTED if drop > 0.05 * peak else CONTRADICTED), "; ".join(lines)


def _claim_fig8_delay(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    ours = res.get("fig5_pwlq")
    if pi is None or ours is None:
        return res.missing_verdict("fig8_pi", "fig5_pwlq"), res.why_missing("fig8_pi" if pi is None else "fig5_pwlq")
    d_pi, d_ours = _delay(pi.trace), _delay(ours.trace)  # type: ignore[arg-type]
    text = (f"T_s reaches half the final reference later than r by {_f(d_pi)} s with PI, by {_f(d_ours)} s "
            f"with pwlq")
    paper = res.get("fig5_pwlq_paper_ct")
    if paper is not None:
        text += f", by {_f(_delay(paper.trace))} s with the paper gains in continuous time"  # type: ignore[arg-type]
    ok = d_pi is not None and d_ours is not None and d_pi > 0.0 and d_pi > d_ours
    return (SUPPORTED if ok else CONTRADICTED), text


def _claim_low_mu(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    plain, integral = res.get("low_mu_pwlq"), res.get("low_mu_pwlq_integral")
    if plain is None or integral is None:
        return (res.missing_verdict("low_mu_pwlq", "low_mu_pwlq_integral"),
                res.why_missing("low_mu_pwlq" if plain is None else "low_mu_pwlq_integral"))
    mp, mi = plain.metrics, integral.metrics
    slipping = mp["lockup_time_s"] is None
    locks = mi["lockup_time_s"] is not None
    verdict = SUPPORTED if slipping and locks else PARTLY if slipping or locks else CONTRADICTED
    return verdict, (f"mu {LOW_MU:g}, {plain.run.duration:g} s: pwlq lock-up {_t(mp['lockup_time_s'])}, "
                     f"final slip {_f(mp['final_slip_rpm'])} rpm, {_f(mp['dissipated_energy_kJ'])} kJ dissipated; "
                     f"pwlq_integral lock-up {_t(mi['lockup_time_s'])}, {_f(mi['dissipated_energy_kJ'])} kJ")


def _claim_compute(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    ours = res.get("fig5_pwlq")
    if ours is None:
        return res.missing_verdict("fig5_pwlq"), res.why_missing("fig5_pwlq")
    m = ours.metrics
    lines = [f"pwlq per step: median {_f(m['compute_time_median_us'])} us, p99 {_f(m['compute_time_p99_us'])} us"]
    online = res.get("fig4_mpc_n2")
    if online is not None:
        mo = online.metrics
        lines.append(f"online MPC N=2: median {_f(mo['compute_time_median_us'])} us, "
                     f"p99 {_f(mo['compute_time_p99_us'])} us")
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "; " + "; ".join(lines)
    me = explicit.metrics
    ratio = me["compute_time_median_us"] / m["compute_time_median_us"]
    lines.insert(1, f"explicit MPC N=2: median {_f(me['compute_time_median_us'])} us, "
                    f"p99 {_f(me['compute_time_p99_us'])} us (median ratio {_f(ratio, 3)})")
    verdict = SUPPORTED if ratio >= 10.0 else PARTLY if ratio > 1.0 else CONTRADICTED
    return verdict, "; ".join(lines) + " (wall-clock time of the Python step on this machine)"


def _flag_counts(result: RunResult) -> str:
    m = result.metrics
    steps = len(result.trace)  # type: ignore[arg-type]
    return (f"{m['infeasible_steps']} infeasible and {m['fallback_steps']} fallback steps of {steps}, "
            f"lock-up {_t(m['lockup_time_s'])}")


def _constraint_counts(result: RunResult) -> str:
    m = result.metrics
    return (f"engine {_f(m['engine_floor_violation_s'])} s under w_e,min (at most "
            f"{_f(m['engine_floor_violation_max_rpm'])} rpm under), slack active in {m['slack_active_steps']} steps")


def _claim_disturbance(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    step = f"{DISTURBANCE_TORQUE:g}"
    lines, hard_shares, soft_used = [], [], []
    for key in (f"dist_mpc_hard_plus{step}", f"dist_mpc_hard_minus{step}"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        m = result.metrics
        hard_shares.append(m["infeasible_steps"] / len(result.trace))  # type: ignore[arg-type]
        lines.append(f"{key}: {_flag_counts(result)}; {_constraint_counts(result)}")
    for key in ("dist_empc", f"dist_empc_plus{step}", f"dist_empc_minus{step}", f"dist_mpc_plus{step}",
                f"dist_mpc_minus{step}"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        m = result.metrics
        if key != "dist_empc":
            soft_used.append(m["slack_active_steps"] > 0 or m["engine_floor_violation_max_rpm"] > 0.0)
        lines.append(f"{key}: {_flag_counts(result)}; {_constraint_counts(result)}")
    for key in (f"dist_pwlq_plus{step}", f"dist_pwlq_minus{step}"):
        result = res.get(key)
        lines.append(f"{key}: {_constraint_counts(result)}" if result is not None else res.why_missing(key))
    if not hard_shares:
        verdict = res.missing_verdict(f"dist_mpc_hard_plus{step}", f"dist_mpc_hard_minus{step}")
        return verdict, f"mu {DISTURBANCE_MU:g}: " + "; ".join(lines)
    if min(hard_shares) >= 0.05:
        verdict = SUPPORTED
    elif max(hard_shares) > 0.0 or any(soft_used):
        verdict = PARTLY
    else:
        verdict = CONTRADICTED
    return verdict, f"mu {DISTURBANCE_MU:g}: " + "; ".join(lines)


def _claim_unstable(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    radii = extra.get("stability")
    if radii is None:
        return NOT_RUN, "experiment stability not selected (--only)"
    poles = radii["paper_slip_poles"]
    fast = poles[np.argmax(np.abs(poles.imag))]
    slowest = float(max(poles.real))
    rates = ", ".join(f"{rate} Hz {_f(value)}" for rate, value in radii["paper_slip_radius"].items())
    sticks = ", ".join(f"{rate} Hz {_f(value)}" for rate, value in radii["paper_stick_radius"].items())
    lines = [f"published slip loop A_1 + B_1 L_1: continuous poles include {fast.real:.1f} +/- {abs(fast.imag):.0f}j "
             f"rad/s and {slowest:.3f} rad/s (slowest); ZOH spectral radius {rates}",
             f"published stick loop spectral radius {sticks}",
             f"synthesized pwlq at {radii['ours_rate_hz']} Hz: slip loop {_f(radii['ours_slip_radius'])}, "
             f"stick loop {_f(radii['ours_stick_radius'])}"]
    sampled = res.get("fig5_pwlq_paper_100hz")
    if sampled is not None:
        share = _demand_at_limits(sampled.trace, DrivelineParams())  # type: ignore[arg-type]
        lines.append(f"paper gains in the 100 Hz loop: clutch demand at 0 or T_c,max in {_f(100 * share, 3)} % of the "
                     f"samples after 0.1 s, max |jerk| {_f(sampled.metrics['max_abs_jerk_mps3'])} m/s^3, T_s tracking "
                     f"RMS {_f(sampled.metrics['ts_tracking_rms_Nm'])} Nm")
    unstable = radii["paper_slip_radius"].get(100, 0.0) > 1.0
    return (SUPPORTED if unstable else CONTRADICTED), "; ".join(lines)


def _claim_paper_continuous(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts, partial = [], [], []
    window = float(extra.get("launch_s", FULL.launch))
    for key in ("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        trace, m = result.trace, result.metrics
        assert trace is not None
        lock = m["lockup_time_s"]
        end = float(trace.time[-1]) if lock is None else lock
        slipping = _window(trace, 0.8, end)
        worst = float(np.max(np.abs(trace.shaft_torque[slipping] - trace.reference[slipping]))) \
            if slipping.any() else None
        jumps = float(np.max(np.abs(np.diff(trace.clutch_demand))))
        tracks = lock is not None and worst is not None and worst <= 0.05 * float(trace.reference[-1])
        verdicts.append(tracks and lock is not None and lock <= window)
        partial.append(tracks)
        lines.append(f"{key}: max |T_s - r| from 0.8 s to lock-up {_f(worst)} Nm (final r "
                     f"{_f(float(trace.reference[-1]))} Nm), largest clutch demand change per 10 ms {_f(jumps)} Nm, "
                     f"lock-up {_t(lock)} of {result.run.duration:g} s at {_f(m['lockup_engine_rpm'])} rpm, "
                     f"min engine {_f(m['min_engine_rpm'])} rpm")
    if not verdicts:
        return res.missing_verdict("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct"), "; ".join(lines)
    lines.append(f"the 100 Hz launches run {window:g} s")
    verdict = SUPPORTED if all(verdicts) else PARTLY if any(partial) else CONTRADICTED
    return verdict, "; ".join(lines)


CLAIMS: tuple[tuple[str, str, str, ClaimFunction], ...] = (
    ("fig4-lockup", "Fig. 4: the explicit MPC (N = 2) locks the clutch up at about 0.8 s.",
     "supported if the explicit MPC N=2 locks within 0.8 +/- 0.2 s", _claim_fig4_lockup),
    ("fig4-stages", "Fig. 4: three stages - the engine is pulled down to its lower bound, the clutch speeds up as "
     "fast as the clutch torque rate allows, the engine is loaded once the clutch sticks.",
     "supported if the engine comes within 2 % of w_e,min before lock-up, the clutch demand rises at its rate "
     "limit in at least half of the slip-phase samples, and the mean engine torque is higher in the 0.2 s after "
     "lock-up than in the 0.2 s before; partly if one or two hold", _claim_fig4_stages),
    ("fig4-regions", "Fig. 4: only very few controller regions are used.",
     "supported if at most 10 % of the partition's regions are visited", _claim_fig4_regions),
    ("fig4-horizon", "Sec. 3.3.1: a longer horizon gives more or less the same responses as N = 2.",
     "supported if the engine speeds differ by at most 50 rpm and the RMS drive-shaft torque difference is at most "
     "5 % of the largest reference", _claim_fig4_horizon),
    ("fig5-smooth", "Fig. 5: at mu 0.2 the PWLQ closes the clutch very smoothly, the states follow their "
     "references and the control action is small.",
     f"supported if the run locks, max |jerk| <= {COMFORT_JERK:g} m/s^3 and the drive-shaft torque RMS error after "
     "lock-up + 0.2 s is at most 5 % of r, for our pwlq (reduced and extended plant) and for the published gains "
     "in continuous time",
     _claim_fig5),
    ("fig6-earlier", "Fig. 6: at mu 0.4 the clutch locks up somewhat earlier and more abruptly.",
     "supported if the lock-up is earlier and the peak jerk higher than at mu 0.2", _claim_fig6_earlier),
    ("fig6-attenuated", "Fig. 6: at mu 0.4 the drive-shaft oscillations are well attenuated.",
     "supported if |T_s - r| settles within 5 % of the final r after lock-up in at most half the time the shaft "
     "damping of the locked driveline alone would take from the same first amplitude", _claim_fig6_attenuated),
    ("fig8-faster", "Fig. 8: the PI engages faster than the PWLQ.",
     "supported if the PI locks earlier than each PWLQ run", _claim_fig8_faster),
    ("fig8-engine", "Fig. 8: unlike the PWLQ, the PI does not slow the engine down first.",
     "supported if the PI's engine speed dip below its start is smaller than each PWLQ run's", _claim_fig8_engine),
    ("fig8-drop", "Fig. 8: with the PI the drive-shaft torque drops to a lower value when w_c passes w_launch.",
     "supported if the mean T_s over the 0.5 s after w_c reaches w_launch is more than 5 % below the peak "
     "before", _claim_fig8_drop),
    ("fig8-delay", "Fig. 8: the PI response shows a small delay; the PWLQ does not.",
     "supported if T_s reaches half the final reference later than r does, and later than with pwlq",
     _claim_fig8_delay),
    ("low-mu", "Sec. 3.4.3: with mu below the nominal the PWLQ keeps slipping; an integrator is needed.",
     f"supported if pwlq never locks at mu {LOW_MU:g} and pwlq_integral does", _claim_low_mu),
    ("compute", "Sec. 5: PWLQ is much faster to compute than explicit MPC.",
     "supported if the explicit MPC's median step time is at least 10 times the PWLQ's", _claim_compute),
    ("disturbance", "Sec. 3.3.2: under disturbances the explicit MPC is very often infeasible.",
     f"with the paper's hard state constraints (online MPC, slack off): supported if at least 5 % of the steps are "
     f"infeasible in each of the +/-{DISTURBANCE_TORQUE:g} Nm engine torque step runs; partly if some are, or if the "
     "softened MPC needs its slack or goes under w_e,min in a step run (engine_floor_violation_s, "
     "slack_active_steps); contradicted otherwise",
     _claim_disturbance),
    ("unstable-100hz", "Our measurement: the published PWLQ gains are unstable when sampled at 100 Hz.",
     "supported if the ZOH spectral radius of the published slip loop at 100 Hz exceeds 1", _claim_unstable),
    ("paper-continuous", "The published gains work in continuous time (the paper's own setting).",
     "supported if, in the continuous-time reference, |T_s - r| stays within 5 % of the final reference from 0.8 s "
     "to lock-up and the clutch locks within the duration of the 100 Hz launches; partly if it tracks and locks "
     "later",
     _claim_paper_continuous),
)
"""Claim id, the claim, the verdict rule, and the function that measures it."""


def evaluate_claims(results: Mapping[str, RunResult], extra: dict[str, Any]) -> list[Evidence]:
    """One :class:`Evidence` per entry of :data:`CLAIMS`."""
    lookup = _Results(results)
    evidence = []
    for claim_id, claim, rule, function in CLAIMS:
        verdict, text = function(lookup, extra)
        evidence.append(Evidence(claim_id, claim, verdict, rule, text))
    return evidence


