"""riskgame.experiments: the paper's claims reproduced in closed loop, as sweeps on Dask.

Each experiment is a list of cells (``cells.Cell``: one SUMO run each, a pure function of its
parameters) and an analysis of their results into ``<out>/<name>/`` (CSV, PNG, ``report.md``).
``runner.reproduce`` runs the cells of the requested experiments as one sweep (``sweep.run_sweep``:
a Dask ``LocalCluster`` or a given scheduler, results cached per cell) and then analyses each.

========================  ==============================================================
``lane-changes``          ego lane changes against its theta in ``highway`` (claim 2)
``merge-distance``        theta_1 x theta_2 merge grid, minimum distance (claim 3)
``merge-yield``           the same grid, probability that the ego yields (claim 4)
``baseline``              neutral vs estimated theta for the human, min-distance RMSE (claim 5)
``trajectories``          a risk-seeking and a risk-averse ego in the same traffic
``theta-vs-cmetric``      held-out SUMO humans on the risk map, class accuracy (claim 1)
``equilibrium-merge``     both agents at the feedback equilibrium, noise sampled: claims 3, 4
``equilibrium-baseline``  the same setting, neutral vs true theta for the human (claim 5)
``two-egos-merge``        the SUMO merge with both agents planned, each its own theta (claims 3, 4)
``safety``                stress test: planner ego vs SUMO reference ego on the same seeds
========================  ==============================================================

Every closed-loop report also gets a "Safety and drivability" section (collisions split into
ego-caused, into the ego and others; headway; |a_x|, |a_y|, jerk; ``run_report``).

The command line is ``riskgame reproduce NAME|all`` (``service/cli/reproduce.py``).
"""
