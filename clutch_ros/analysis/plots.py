"""Figures of a launch, with the panels of the paper's Figs 4-8.

Every function takes :class:`~clutch_ros.core.trace.RunTrace` objects, so the
launcher, ``clutch_ros analyze`` and the paper report draw the same figures.
Figures are built with :class:`matplotlib.figure.Figure` (no pyplot state, no
display), and written as PNG when a path is given.

Panels, top to bottom:

1. engine speed w_e and clutch speed w_c (rpm);
2. drive-shaft torque T_s with the reference r (Nm);
3. transmitted clutch torque T_c, clutch demand, engine torque T_e and the
   engine request (Nm);
4. the controller's mode (slip 0 / stick 1), the plant's true mode, and the
   explicit-MPC region when there is one;
5. the remaining states and the vehicle response: slip speed w_e - w_c and
   shaft twist rate w_c/i - w_wheel (rad/s), vehicle acceleration (m/s^2).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.core.trace import RunTrace

__all__ = ["launch_figure", "comparison_figure", "PANEL_TITLES", "SOLID_SIGNALS", "DASHED_SIGNALS"]

PANEL_TITLES = (
    "engine and clutch speed",
    "drive-shaft torque",
    "clutch and engine torque",
    "controller mode and region",
    "states and vehicle response",
)


SOLID_SIGNALS = "solid: w_e, T_s, T_c, controller mode, w_e - w_c"
"""The signal of each panel a comparison figure draws as a solid line."""
DASHED_SIGNALS = "dashed: w_c, T_e, plant stick, w_c/i - w_wheel"
"""The signal of each panel a comparison figure draws as a dashed line."""


def _gear_ratio(trace: RunTrace, gear_ratio: float | None) -> float:
    if gear_ratio is not None:
        return float(gear_ratio)
    parameters = trace.metadata.get("clutch_ros.run", {}).get("parameters") or {}
    plant = parameters.get("/plant", {}) if isinstance(parameters, Mapping) else {}
    try:
        return float(plant.get("gear_ratio", DrivelineParams().gear_ratio))
    except (AttributeError, TypeError, ValueError):
        return DrivelineParams().gear_ratio


def _axes(figure: Figure) -> list[Axes]:
    axes = figure.subplots(len(PANEL_TITLES), 1, sharex=True)
    for ax, title in zip(axes, PANEL_TITLES):
        ax.set_title(title, fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[-1].set_xlabel("time (s)")
    return list(axes)


def _draw(axes: list[Axes], trace: RunTrace, *, gear_ratio: float, label: str = "", color: str | None = None,
          overlay: bool = False, show_reference: bool = True) -> None:
    t = trace.time
    tag = f"{label} " if label else ""
    style = {"color": color} if color else {}
    speed, shaft, torque, mode, states = axes

    speed.plot(t, trace.engine_speed / RPM, label=f"{tag}w_e", **style)
    speed.plot(t, trace.clutch_speed / RPM, "--", label=f"{tag}w_c", **style)
    speed.set_ylabel("rpm", fontsize=8)

    shaft.plot(t, trace.shaft_torque, label=f"{tag}T_s", **style)
    if trace.has("reference") and show_reference:
        shaft.plot(t, trace.reference, ":", label="r", color="k")
    shaft.set_ylabel("Nm", fontsize=8)

    torque.plot(t, trace.clutch_torque, label=f"{tag}T_c", **style)
    if not overlay:
        if trace.has("clutch_demand"):
            torque.plot(t, trace.clutch_demand, ":", label="T_c demand")
        torque.plot(t, trace.engine_torque, label="T_e")
        if trace.has("engine_request"):
            torque.plot(t, trace.engine_request, ":", label="T_e request")
    else:
        torque.plot(t, trace.engine_torque, "--", label=f"{tag}T_e", **style)
    torque.set_ylabel("Nm", fontsize=8)

    if trace.has("controller_mode"):
        mode.step(t, np.where(trace.controller_mode >= 0, trace.controller_mode, np.nan), where="post",
                  label=f"{tag}controller mode", **style)
    mode.step(t, trace.locked.astype(float), where="post", linestyle="--", label=f"{tag}plant stick", **style)
    mode.set_ylabel("slip 0 / stick 1", fontsize=8)
    mode.set_ylim(-0.2, 1.2)
    if trace.has("controller_region") and not overlay:
        region_axis = mode.twinx()
        region = np.where(trace.controller_region >= 0, trace.controller_region, np.nan)
        region_axis.step(t, region, where="post", color="tab:gray", linewidth=0.8, label="region")
        region_axis.set_ylabel("eMPC region", fontsize=8)
        region_axis.tick_params(labelsize=8)

    states.plot(t, trace.slip_speed, label=f"{tag}w_e - w_c", **style)
    states.plot(t, trace.clutch_speed / gear_ratio - trace.wheel_speed, "--", label=f"{tag}w_c/i - w_wheel",
                **style)
    states.set_ylabel("rad/s", fontsize=8)
    if trace.has("vehicle_accel") and not overlay:
        accel_axis = states.twinx()
        accel_axis.plot(t, trace.vehicle_accel, color="tab:red", linewidth=0.8, label="a")
        accel_axis.set_ylabel("a (m/s^2)", fontsize=8)
        accel_axis.tick_params(labelsize=8)


def _finish(figure: Figure, axes: list[Axes], title: str, path: str | Path | None) -> Figure:
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best", ncol=2)
    if title:
        figure.suptitle(title, fontsize=10)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=110)
    return figure


def launch_figure(trace: RunTrace, path: str | Path | None = None, *, title: str = "",
                  gear_ratio: float | None = None) -> Figure:
    """The five panels of one launch; saved as PNG to ``path`` when given.

    ``gear_ratio`` i (for the shaft twist rate) defaults to the recorded plant
    parameter, else the :class:`~clutch_ros.core.params.DrivelineParams` default.
    """
    figure = Figure(figsize=(8.0, 11.0), layout="constrained")
    axes = _axes(figure)
    _draw(axes, trace, gear_ratio=_gear_ratio(trace, gear_ratio))
    return _finish(figure, axes, title, path)


def comparison_figure(traces: Mapping[str, RunTrace], path: str | Path | None = None, *, title: str = "",
                      gear_ratio: float | None = None) -> Figure:
    """The same panels with several launches overlaid, one colour per run (``label -> trace``)."""
    if not traces:
        raise ValueError("comparison_figure needs at least one trace")
    from matplotlib.lines import Line2D

    figure = Figure(figsize=(8.0, 11.0), layout="constrained")
    axes = _axes(figure)
    colors = [f"C{k % 10}" for k in range(len(traces))]
    for k, ((label, trace), color) in enumerate(zip(traces.items(), colors)):
        # one reference line: the runs of a comparison normally share the reference
        _draw(axes, trace, gear_ratio=_gear_ratio(trace, gear_ratio), label=label, color=color, overlay=True,
              show_reference=k == 0)
    # One legend outside the axes: a colour per run, a line style per signal.
    runs = [Line2D([], [], color=color, label=label) for label, color in zip(traces, colors)]
    styles = [Line2D([], [], color="0.3", linestyle="-", label=SOLID_SIGNALS),
              Line2D([], [], color="0.3", linestyle="--", label=DASHED_SIGNALS),
              Line2D([], [], color="k", linestyle=":", label="r (reference)")]
    figure.legend(handles=runs + styles, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    if title:
        figure.suptitle(title, fontsize=10)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=110)
    return figure
