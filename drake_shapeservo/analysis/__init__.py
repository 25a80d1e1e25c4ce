"""Analysis of runs: metrics, statistics, tables and figures.

Pure functions over logged arrays; no Drake systems. ``metrics`` computes
errors, convergence, decay rates and the shape subspace a run could reach;
``plots`` draws them.
"""
