"""``clutch_ros paper``: the experiments of the source paper rerun on this package, with figures and a report.

The paper (van der Heijden et al., "Hybrid optimal control of dry clutch
engagement") shows four launch figures and makes a handful of qualitative
claims. This module reruns each figure twice, once in the paper's
configuration and once in ours, and writes into one directory

* one PNG per experiment in the panels of :mod:`clutch_ros.analysis.plots`, and
  comparison overlays;
* ``REPORT.md``: the launch metrics (docs/metrics.md) of every run
  (:func:`clutch_ros.analysis.metrics.launch_metrics`), and for each claim of the
  paper the measured evidence for or against it, with a verdict computed
  from the measured numbers by the rule stated next to it;
* ``metrics.json``: the same metrics and evidence, machine readable.

The package is split in three: :mod:`.plan` (the runs and how one is executed),
:mod:`.claims` (each claim of the paper judged on the measured runs) and
:mod:`.report` (figures, ``REPORT.md`` and the command line).

Every closed-loop run on the 100 Hz loop is :func:`clutch_ros.analysis.sim.simulate`,
the headless path whose traces equal a lock-step run through the ROS nodes.
The published PWLQ gains are continuous-time gains; besides their 100 Hz run
they are run in :func:`~clutch_ros.analysis.continuous.continuous_reference`, where the law acts continuously
on the reduced driveline (fixed-step RK4 at 10 kHz, the law evaluated inside
every stage).

Experiments (``--only`` takes their names):

``fig4``
    Launch MPC, explicit with the paper's horizon N = 2, the same problem
    solved online with N = 2, and every longer horizon available (packaged
    explicit partitions, and online with the largest horizon
    :class:`~clutch_ros.mpc.problem.EmpcConfig` accepts).
``fig5``, ``fig6``
    PWLQ at mu = 0.2 and 0.4: the gains synthesized for 100 Hz (``pwlq``),
    the published gains at 100 Hz (``pwlq_paper``), and the published gains
    in the continuous-time reference.
``fig8``
    The PI baseline at mu = 0.2, against the PWLQ runs of ``fig5``.
``low_mu``
    mu = 0.15, below the design value: ``pwlq`` against ``pwlq_integral``.
``disturbance``
    Explicit MPC at mu = 0.3 with +10 Nm and -10 Nm engine torque steps
    (:class:`~clutch_ros.analysis.sim.StepDisturbance`), counting infeasible and
    fallback steps; the online MPC and the PWLQ under the same steps.
``stability``
    Spectral radii of the published and the synthesized PWLQ loops under
    zero-order hold, and the continuous-time poles of the published ones.
"""


from clutch_ros.analysis.continuous import CONTINUOUS_STRATEGIES, continuous_reference
from clutch_ros.experiments.paper.claims import Evidence, evaluate_claims
from clutch_ros.experiments.paper.plan import EXPERIMENTS, Run, RunResult, execute, plan_runs, spectral_radii
from clutch_ros.experiments.paper.report import main, write_report

__all__ = ["EXPERIMENTS", "CONTINUOUS_STRATEGIES", "Run", "RunResult", "Evidence", "continuous_reference",
           "plan_runs", "execute", "evaluate_claims", "spectral_radii", "write_report", "main"]
