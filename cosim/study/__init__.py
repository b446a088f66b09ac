"""The study layer: trials, Monte Carlo sweeps and their results.

Modules
    :mod:`cosim.study.trial`
        :func:`run_trial`, one trial with the usual trimmings (a Rerun recording, a progress line, a
        wall-clock limit): what ``cosim run`` does.
    :mod:`cosim.study.sweep`
        The sweep file (:class:`Sweep`, :class:`ConfigSpec`, :func:`load_sweep`), the naming of grid
        configurations, the common-random-number seeds (:func:`world_seed`, :func:`agent_seed`,
        :func:`config_key`) and the ``cosim run`` command that reproduces one row (:func:`run_argv`,
        :func:`show_command`).
    :mod:`cosim.study.executors`
        Where trials run: :func:`run_local` (spawned worker processes, a dead worker replaced and its
        trial retried) and :func:`run_dask` (a Dask cluster); :func:`run_task` is the worker's side.
    :mod:`cosim.study.store`
        The SQLite results store (:class:`ResultsStore`, the only module of cosim that speaks SQL),
        :func:`read_outcomes` for the report and the export to CSV or Parquet.

The ``cosim sweep`` command that ties them together is :mod:`cosim.cli.sweep`.
"""
