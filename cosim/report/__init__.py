"""The report layer: statistics, tables and figures from a sweep's results store.

Modules, one job each
    :mod:`cosim.report.loading`
        Per-configuration samples from the store (censoring-aware, :class:`ConfigData`, :func:`load`) and
        how two configurations' trials pair up (:func:`is_paired`, :func:`pair_up`).
    :mod:`cosim.report.estimators`
        The estimators and tests: Kaplan-Meier, Holm's correction, the one-tailed Wilcoxon rank-sum and
        signed-rank tests, the Hodges-Lehmann shift with its bootstrap interval (:func:`compare`), KS
        goodness of fit with parametric-bootstrap p-values.
    :mod:`cosim.report.figures`
        The Fig. 7/8-style matplotlib figures and the Kaplan-Meier curves.
    :mod:`cosim.report.tables`
        Markdown and plain-text tables and the report's CSV files: every table the report writes and the
        study tools in ``tools/`` print.
    :mod:`cosim.report.build`
        :func:`report`, which writes the tables, figures and ``report.md`` into a folder.
    :mod:`cosim.report.trajectory`
        A trial's trajectories as a static figure (``--figure``, ``cosim plot``, ``--trajectories``).

The ``cosim report`` command is :mod:`cosim.cli.report`.
"""

from cosim.report.build import report
from cosim.report.estimators import (ALPHA, BOOTSTRAP, RankSample, bootstrap_interval, compare, hl_interval,
                                     hodges_lehmann, holm, kaplan_meier, km_quantile, ks_exponential, ks_geometric,
                                     mean_difference, mwu_greater, signed_rank_matrix, signed_rank_p, summary_rows,
                                     wilcoxon_matrix)
from cosim.report.loading import ConfigData, Pairs, config_from_name, is_paired, load, pair_up
from cosim.report.tables import format_compare

__all__ = ["ALPHA", "BOOTSTRAP", "ConfigData", "Pairs", "RankSample", "bootstrap_interval", "compare",
           "config_from_name", "format_compare", "hl_interval", "hodges_lehmann", "holm", "is_paired", "kaplan_meier",
           "km_quantile", "ks_exponential", "ks_geometric", "load", "mean_difference", "mwu_greater", "pair_up",
           "report", "signed_rank_matrix", "signed_rank_p", "summary_rows", "wilcoxon_matrix"]
