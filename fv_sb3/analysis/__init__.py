"""Analysis of saved study outputs: Table III and the other tables and figures
(:mod:`fv_sb3.analysis.reports`), IQM, stratified bootstrap and probability of improvement
(:mod:`fv_sb3.analysis.stats`), the completion-vs-battery trade-off, the fleet-size report and the
comparison of a run with a committed record. Nothing here trains; it may import :mod:`fv_sb3.study`,
:mod:`fv_sb3.evaluation`, :mod:`fv_sb3.env` and the root modules.
"""
