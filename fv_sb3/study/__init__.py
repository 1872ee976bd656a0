"""The study: the ablation grid of Table III (jobs, their settings and run folders, result files, planning and
resuming, running the jobs through :mod:`fv_sb3.scheduler`). It may import :mod:`fv_sb3.training`,
:mod:`fv_sb3.deploy`, :mod:`fv_sb3.evaluation`, :mod:`fv_sb3.marl`, :mod:`fv_sb3.env` and the root modules;
reports (:mod:`fv_sb3.analysis`) and launchers (:mod:`fv_sb3.launch`) read it, it reads neither.
"""
