"""TensorBoard dashboards: a Custom Scalars layout and an HParams session per training run
(:mod:`~fv_sb3.dashboards.layout`, :mod:`~fv_sb3.dashboards.hparams`), one HParams session per Optuna
trial of a tuning study (:mod:`~fv_sb3.dashboards.study`), and a board per ablation grid with the
across-seed mean and 95% interval of each held-out KPI (:mod:`~fv_sb3.dashboards.grid`).

The study and grid boards are rebuilt whole from saved results, with fixed event-file names and
wall times taken from the results (:mod:`~fv_sb3.dashboards.events`), so that rebuilding an unchanged
study writes the same bytes.

The study and grid boards read the tuning and ablation modules: import them from their modules
(``fv_sb3.dashboards.study``, ``fv_sb3.dashboards.grid``); the per-run parts are importable from here.
The room may import :mod:`fv_sb3.training`, :mod:`fv_sb3.study`, :mod:`fv_sb3.analysis`, :mod:`fv_sb3.tuning`
and the rooms below them; only the training session, the study's reports and tuning's outputs import it.
"""

from fv_sb3.dashboards.hparams import end_run_session, log_run_start, start_run_session
from fv_sb3.dashboards.layout import RUN_LAYOUT, eval_band, tensorboard_writer

__all__ = ["RUN_LAYOUT", "end_run_session", "eval_band", "log_run_start", "start_run_session", "tensorboard_writer"]
