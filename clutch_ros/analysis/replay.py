"""Recorded states replayed against a controller, offline; the ``clutch_ros replay`` arguments.

Republishing sends the recorded serialized messages with their recorded
timing (the receive times; ``--timing stamp`` uses the header stamps, the
simulation time, instead; ``--rate`` scales it, ``--loop`` repeats), on all or some topics
(``--topics``, ``--exclude``) and optionally under other names
(``--remap /from:=/to``). The recorded ``/clock`` is republished like any
topic; ``--clock HZ`` instead publishes the playback time of the bag on
``/clock`` at HZ, as ``ros2 bag play --clock`` does.

``--against STRATEGY`` needs no ROS: it feeds the recorded states and
references, sample by sample, to that controller behind the
:class:`~clutch_ros.control.supervisor.Supervisor` (plant and controller
parameters as recorded) and reports how its commands differ from the recorded
ones: the largest and the RMS difference per channel and the first step that
differs by more than ``--tolerance``; ``--csv`` writes every step.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clutch_ros.bag import ANALYSIS_TOPICS, BagError, load_trace
from clutch_ros.control.base import UnknownStrategyError, make_controller, strategy_names
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Measurement, ReferenceSample
from clutch_ros.core.trace import RunTrace

__all__ = ["Comparison", "replay_against", "recorded_parameters", "parser", "against"]

CHANNELS = ("clutch_demand", "engine_request")


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Recorded and replayed commands at the compared samples (Nm), with the summary statistics."""

    strategy: str
    time: NDArray[np.float64]
    recorded: NDArray[np.float64]  # (n, 2): clutch demand, engine request
    replayed: NDArray[np.float64]
    recorded_mode: NDArray[np.int64]
    replayed_mode: NDArray[np.int64]
    tolerance: float

    @property
    def difference(self) -> NDArray[np.float64]:
        return self.replayed - self.recorded

    def first_difference(self) -> int | None:
        """Index of the first compared step where a channel differs by more than ``tolerance``."""
        over = np.any(np.abs(self.difference) > self.tolerance, axis=1)
        return int(np.argmax(over)) if np.any(over) else None

    def summary(self) -> dict[str, Any]:
        diff = self.difference
        first = self.first_difference()
        result: dict[str, Any] = {"strategy": self.strategy, "steps": int(self.time.size),
                                  "tolerance_Nm": self.tolerance}
        for c, name in enumerate(CHANNELS):
            column = np.abs(diff[:, c])
            over = np.flatnonzero(column > self.tolerance)
            result[name] = {
                "max_abs_diff_Nm": float(column.max()) if column.size else 0.0,
                "rms_diff_Nm": float(np.sqrt(np.mean(column**2))) if column.size else 0.0,
                "differing_steps": int(over.size),
                "first_differing_step": int(over[0]) if over.size else None,
            }
        known = (self.recorded_mode >= 0) & (self.replayed_mode >= 0)
        result["mode_mismatches"] = int(np.sum(self.recorded_mode[known] != self.replayed_mode[known]))
        if first is None:
            result["first_difference"] = None
        else:
            result["first_difference"] = {
                "step": first, "time_s": float(self.time[first]),
                "recorded": [float(v) for v in self.recorded[first]],
                "replayed": [float(v) for v in self.replayed[first]]}
        return result

    def write_csv(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "time_s", "recorded_clutch_Nm", "replayed_clutch_Nm", "diff_clutch_Nm",
                             "recorded_engine_Nm", "replayed_engine_Nm", "diff_engine_Nm",
                             "recorded_mode", "replayed_mode"])
            diff = self.difference
            for k in range(self.time.size):
                writer.writerow([k, repr(float(self.time[k])),
                                 repr(float(self.recorded[k, 0])), repr(float(self.replayed[k, 0])),
                                 repr(float(diff[k, 0])), repr(float(self.recorded[k, 1])),
                                 repr(float(self.replayed[k, 1])), repr(float(diff[k, 1])),
                                 int(self.recorded_mode[k]), int(self.replayed_mode[k])])


def recorded_parameters(trace: RunTrace) -> tuple[DrivelineParams, ControllerParams]:
    """Plant design parameters and controller settings as the recorded controller node had them."""
    parameters = trace.metadata.get("clutch_ros.run", {}).get("parameters") or {}
    node = parameters.get("/controller", {}) if isinstance(parameters, Mapping) else {}
    if not isinstance(node, Mapping):
        node = {}

    def build(cls: type, skip: set[str]) -> Any:
        names = {f.name for f in dataclasses.fields(cls)} - skip
        return cls.from_mapping({k: v for k, v in node.items() if k in names})

    return build(DrivelineParams, set()), build(ControllerParams, {"strategy"})


def replay_against(trace: RunTrace, strategy: str, *, options: Mapping[str, Any] | None = None,
                   plant: DrivelineParams | None = None, settings: ControllerParams | None = None,
                   tolerance: float = 1e-6) -> Comparison:
    """Feed the recorded states and references to ``strategy`` and compare its commands with the recorded ones.

    Every sample with a recorded reference is fed, in order; samples with a
    recorded command are compared. ``plant`` and ``settings`` default to the
    recorded parameters.
    """
    if plant is None or settings is None:
        recorded_plant, recorded_settings = recorded_parameters(trace)
        plant = plant or recorded_plant
        settings = settings or recorded_settings
    supervisor = Supervisor(make_controller(strategy, plant, options), plant, settings)
    stamps = np.round(trace.time * 1e9).astype(np.int64)
    times, recorded, replayed, recorded_mode, replayed_mode = [], [], [], [], []
    for k in range(len(trace)):
        if not np.isfinite(trace.reference[k]):
            continue
        y = Measurement(stamp_ns=int(stamps[k]), engine_speed=float(trace.engine_speed[k]),
                        clutch_speed=float(trace.clutch_speed[k]), wheel_speed=float(trace.wheel_speed[k]),
                        engine_torque=float(trace.engine_torque[k]), clutch_torque=float(trace.clutch_torque[k]),
                        shaft_torque=float(trace.shaft_torque[k]))

        def field(values: NDArray[np.float64], k: int = k) -> float:
            return float(values[k]) if np.isfinite(values[k]) else 0.0

        ref = ReferenceSample(stamp_ns=int(stamps[k]), r=float(trace.reference[k]), r_d1=field(trace.reference_d1),
                              r_d2=field(trace.reference_d2), r_d3=field(trace.reference_d3),
                              engine_launch_speed=field(trace.engine_launch_speed), pedal=field(trace.pedal))
        out = supervisor.step(y, ref)
        if np.isfinite(trace.clutch_demand[k]) and np.isfinite(trace.engine_request[k]):
            times.append(trace.time[k])
            recorded.append((trace.clutch_demand[k], trace.engine_request[k]))
            replayed.append((out.command.clutch_torque, out.command.engine_torque))
            recorded_mode.append(int(trace.controller_mode[k]))
            replayed_mode.append(int(out.mode))
    return Comparison(strategy=strategy, time=np.array(times, dtype=float),
                      recorded=np.array(recorded, dtype=float).reshape(-1, 2),
                      replayed=np.array(replayed, dtype=float).reshape(-1, 2),
                      recorded_mode=np.array(recorded_mode, dtype=np.int64),
                      replayed_mode=np.array(replayed_mode, dtype=np.int64), tolerance=float(tolerance))


def format_comparison(summary: Mapping[str, Any], bag: Path) -> str:
    lines = [f"replay of {bag} against {summary['strategy']!r}: {summary['steps']} steps compared",
             f"{'channel':<16} {'max |diff| Nm':>14} {'RMS Nm':>12} {'steps > tol':>12} {'first':>7}"]
    for name in CHANNELS:
        c = summary[name]
        first = "-" if c["first_differing_step"] is None else str(c["first_differing_step"])
        lines.append(f"{name:<16} {c['max_abs_diff_Nm']:>14.6g} {c['rms_diff_Nm']:>12.6g} "
                     f"{c['differing_steps']:>12d} {first:>7}")
    first = summary["first_difference"]
    if first is None:
        lines.append(f"no step differs by more than {summary['tolerance_Nm']:g} Nm")
    else:
        rec, rep = first["recorded"], first["replayed"]
        lines.append(f"first differing step {first['step']} at t = {first['time_s']:.3f} s: "
                     f"clutch {rec[0]:.6g} recorded, {rep[0]:.6g} replayed; "
                     f"engine {rec[1]:.6g} recorded, {rep[1]:.6g} replayed")
    lines.append(f"controller mode differs at {summary['mode_mismatches']} steps")
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros replay",
                                     description="Republish a bag, or replay its states against a controller.")
    parser.add_argument("bag", type=Path, help="bag directory or .mcap file")
    play = parser.add_argument_group("republishing")
    play.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    play.add_argument("--loop", action="store_true", help="play again from the start until interrupted")
    play.add_argument("--timing", choices=("log", "stamp"), default="log",
                      help="schedule by receive (log) time, as recorded, or by header stamp, i.e. simulation "
                           "time (a lock-step run then plays at the speed it simulates)")
    play.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    play.add_argument("--exclude", nargs="+", default=[], metavar="TOPIC", help="leave these topics out")
    play.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM under the name TO")
    play.add_argument("--clock", type=float, default=0.0, metavar="HZ",
                      help="publish the bag's playback time on /clock at HZ (the recorded /clock is then left out)")
    play.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                      help="before playing, wait up to 10 s until every topic has N subscribers")
    against = parser.add_argument_group("replay against a controller (no ROS)")
    against.add_argument("--against", metavar="STRATEGY", help=f"one of {', '.join(strategy_names())}")
    against.add_argument("--options", default="{}", metavar="JSON", help="controller constructor options")
    against.add_argument("--tolerance", type=float, default=1e-6, metavar="NM",
                         help="difference counted as a differing step (default 1e-6 Nm)")
    against.add_argument("--csv", type=Path, metavar="OUT.csv", help="write every compared step")
    against.add_argument("--json", action="store_true", help="print the summary as JSON")
    against.add_argument("--check", action="store_true", help="exit with 1 when any step differs")
    return parser


def against(args: argparse.Namespace) -> int:
    """``clutch_ros replay BAG --against STRATEGY ...``: the comparison, printed; the exit code."""
    try:
        options = json.loads(args.options)
        if not isinstance(options, dict):
            raise ValueError("not a JSON object")
    except ValueError as exc:
        print(f"clutch_ros replay: --options is not a JSON object ({exc})", file=sys.stderr)
        return 2
    try:
        trace = load_trace(args.bag, require=ANALYSIS_TOPICS)
        comparison = replay_against(trace, args.against, options=options, tolerance=args.tolerance)
    except BagError as exc:
        print(f"clutch_ros replay: {args.bag}: {exc}", file=sys.stderr)
        return 1
    except (UnknownStrategyError, ParameterError, TypeError, ValueError, OSError) as exc:
        print(f"clutch_ros replay: cannot run {args.against!r} on {args.bag}: {exc}", file=sys.stderr)
        return 2
    summary = comparison.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_comparison(summary, args.bag))
    if args.csv:
        comparison.write_csv(args.csv)
        print(f"steps: {args.csv}", file=sys.stderr)
    return 1 if args.check and summary["first_difference"] is not None else 0
