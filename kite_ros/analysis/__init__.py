"""Analysis that reproduces the paper from the model: equilibria, modes, stability, orbits.

Modules: :mod:`~kite_ros.analysis.branches` (equilibria on grids, branches in W0 and δ),
:mod:`~kite_ros.analysis.linear` (stacked Jacobians), :mod:`~kite_ros.analysis.mode_shapes`
(Tables 2–3, Figs. 6–7), :mod:`~kite_ros.analysis.stability_map` (Fig. 8, lines A and B),
:mod:`~kite_ros.analysis.orbits` (periodic orbits, Floquet multipliers, continuation),
:mod:`~kite_ros.analysis.bifurcation` (Fig. 9, Hopf criticality), :mod:`~kite_ros.analysis.gust`
(Figs. 11–12), :mod:`~kite_ros.analysis.kites` (the Fig. 3 kite), :mod:`~kite_ros.analysis.
figures` and :mod:`~kite_ros.analysis.cli` (``kite-analyze``).
"""
