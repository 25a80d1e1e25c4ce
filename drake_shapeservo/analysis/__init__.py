"""Analysis of runs: metrics, statistics, tables and figures.

Pure functions over logged arrays; no Drake systems. One module per job:

  metrics      shape errors of a run, error scales, RunMetrics
  convergence  trailing median, convergence time, exponential decay fits
  true_shape   the true centreline against a taught rest shape
  centreline_metrics  a centreline run's point errors and metrics
  centreline_plots    its point errors over time, target/start/final rods
  subspace     the admissible and achievable shape subspace (J_S, P)
  statistics   sign agreement, correlation, fit-residual statistics
  tables       strict JSON and markdown / plain-text tables
  plots        the figures (matplotlib, no windows)
  inputs       the input checks they share and AnalysisInputError
"""
