"""Launch controllers behind one step contract (:class:`Controller`), and what surrounds them.

* :mod:`.base`: the :class:`Controller` protocol and the strategy table;
* :mod:`.pwlq`, :mod:`.pwlq_synthesis`: piecewise-linear quadratic control and its LMI synthesis;
* :mod:`.empc`, :mod:`.empc_build`: explicit and online hybrid MPC, and the offline build;
* :mod:`.pi`: the PI baseline;
* :mod:`.supervisor`: limits, stall guard, lock-up ramp and bumpless switching around any strategy;
* :mod:`.reference`, :mod:`.feedforward`: the drive-shaft torque reference and its feedforward;
* :mod:`.failsafe`: stamp pairing of states and references, and the plant's command guard.

May import: :mod:`clutch_ros.core`, :mod:`clutch_ros.plant` and :mod:`clutch_ros.mpc`.
"""

from clutch_ros.control.base import STRATEGIES, Controller, UnknownStrategyError, make_controller, strategy_names

__all__ = ["STRATEGIES", "Controller", "UnknownStrategyError", "make_controller", "strategy_names"]
