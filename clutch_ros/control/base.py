"""The one step contract every controller satisfies, and the strategy table."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample

__all__ = ["Controller", "STRATEGIES", "UnknownStrategyError", "make_controller", "strategy_names"]


@runtime_checkable
class Controller(Protocol):
    """A launch controller: one call per sample, ``out = controller.step(y, ref)``.

    Implementations are plain Python objects with no ROS imports. They are built
    as ``Cls(plant, **options)`` where ``plant`` holds the nominal design
    parameters, and keep whatever internal state they need between steps.
    """

    name: str

    def reset(self) -> None:
        """Forget all internal state (integrators, previous inputs)."""

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """Prepare to take over from ``previous`` (the last command applied) without a bump."""

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        """Return the command for the sample ``y`` and the reference ``ref`` of the same stamp."""


# name -> "module:Class"; imported on first use so that one strategy's heavy
# dependencies (cvxpy, highspy) never load for another.
STRATEGIES: dict[str, str] = {
    "pwlq": "clutch_ros.control.pwlq:PwlqController",
    "pwlq_paper": "clutch_ros.control.pwlq:PaperPwlqController",
    "pwlq_integral": "clutch_ros.control.pwlq:IntegralPwlqController",
    "empc": "clutch_ros.control.empc:ExplicitMpcController",
    "mpc": "clutch_ros.control.empc:OnlineMpcController",
    "pi": "clutch_ros.control.pi:PiController",
}


class UnknownStrategyError(ValueError):
    """The strategy name is not in :data:`STRATEGIES`."""

    def __init__(self, name: str) -> None:
        super().__init__(f"unknown strategy {name!r}; valid strategies are {', '.join(strategy_names())}")
        self.name = name


def strategy_names() -> list[str]:
    return list(STRATEGIES)


def controller_class(name: str) -> type:
    try:
        target = STRATEGIES[name]
    except KeyError:
        raise UnknownStrategyError(name) from None
    module_name, _, class_name = target.partition(":")
    return getattr(importlib.import_module(module_name), class_name)


def make_controller(name: str, plant: DrivelineParams | None = None,
                    options: Mapping[str, Any] | None = None) -> Controller:
    """Build the controller registered as ``name`` for the nominal ``plant``."""
    cls = controller_class(name)
    return cls(plant or DrivelineParams(), **dict(options or {}))
