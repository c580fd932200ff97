"""Sweeps: a study's grid of scenarios over seeds, one task per (point, seed), on Dask.

``load_study`` reads and validates a study file (every point's scenario included);
``run_sweep`` runs its tasks on a Dask cluster (an embedded ``LocalCluster`` by default, or
an existing scheduler), writing each task's row to a Parquet dataset as it finishes;
``aggregate`` gives the table over seeds (mean and 95 % confidence interval).
"""

from ger_abm.sweep.study import FigureSpec, Point, Study, Task, load_study

__all__ = ["FigureSpec", "Point", "Study", "Task", "load_study"]
