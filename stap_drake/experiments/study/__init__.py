"""Studies over many runs: law comparisons and parameter sweeps (paper Figs. 5, 8-10).

Both describe each run as a set of overrides of one base scenario
(``{"planner.law": "sta_sign"}``, ``{"planner.k_a": 5.0}``), run them on any
``concurrent.futures.Executor`` (a local process pool by default, a Dask
cluster with ``--dask-scheduler``) and cache each run's result as
``DIR/runs/<key>.json``, the key naming the overrides and hashing the base
scenario and the code (package version plus a hash of the package source and
models, :func:`~stap_drake.experiments.study.runs.code_id`), so a re-run skips
what is already done by the same code and the table's ``from cache`` column
says which results were reused. A run that fails is a row of the table with
its error, never an exception of the study.

- :mod:`~stap_drake.experiments.study.params`: parameter names, values and overrides;
- :mod:`~stap_drake.experiments.study.runs`: the cache keys and the runs on an executor;
- :mod:`~stap_drake.experiments.study.tables`: the markdown tables and their rows;
- :mod:`~stap_drake.experiments.study.compare`, :mod:`~stap_drake.experiments.study.sweep`:
  the two studies and what they write;
- :mod:`~stap_drake.experiments.study.plots`: their figures.

::

    stap-drake compare diagrams/fig8.yaml --laws sta_tanh,sta_sign,fixed_proportion,drake_diffik \\
        --out DIR
    stap-drake sweep diagrams/fig5.yaml --param k_a=1,5,10,20 --out DIR
"""
