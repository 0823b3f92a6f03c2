"""Campaigns: many runs of one scenario with values varied, in parallel, each judged by requirements.

* ``spec``: the campaign file (base scenario, grid, draws, requirements);
* ``sampling``: each run's seed, values and checked scenario;
* ``requirements``: what a run must meet;
* ``execution``: the task function and the campaign's loop (a process pool or a Dask cluster);
* ``cluster``: the Dask executor (optional extra ``etv-hil[dask]``);
* ``results``: the table (CSV, Parquet);
* ``report``: ``summary.md`` and the figures.
"""
