"""Training one run: :class:`~fv_sb3.training.session.TrainConfig` and the training session (fresh or
resumed), the SB3 callbacks (KPIs, held-out evaluation, progress bar), checkpoints that resume a run exactly,
and the run folder's files. It may import :mod:`fv_sb3.marl`, :mod:`fv_sb3.evaluation`,
:mod:`fv_sb3.deploy`, :mod:`fv_sb3.env` and the root modules; the study, tuning and launchers build on it,
never the other way.
"""
