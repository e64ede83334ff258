"""Launch controllers behind one step contract (:class:`Controller`)."""

from .base import STRATEGIES, Controller, UnknownStrategyError, make_controller, strategy_names

__all__ = ["STRATEGIES", "Controller", "UnknownStrategyError", "make_controller", "strategy_names"]
