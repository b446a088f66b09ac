"""The report layer: statistics and figures from a sweep's results store.

Modules
    :mod:`cosim.report.stats`
        Loading per-configuration samples from the store (censoring-aware), the estimators and tests
        (Kaplan-Meier, Holm's correction, the one-tailed Wilcoxon rank-sum matrix, KS goodness of fit
        with parametric-bootstrap p-values), the Fig. 7/8-style matplotlib figures, and :func:`report`,
        which writes the tables, figures and ``report.md`` into a folder.

The ``cosim report`` command is :mod:`cosim.cli.report`.
"""
