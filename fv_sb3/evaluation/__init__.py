"""Evaluating policies: the heuristic baselines behind one small policy interface
(:mod:`fv_sb3.evaluation.heuristics`), the evaluation protocol and its KPIs
(:mod:`fv_sb3.evaluation.protocol`), policies of the user's own named ``package.module:Name``
(:mod:`fv_sb3.evaluation.policy_spec`) and the planning references that plan on copies of the env
(:mod:`fv_sb3.evaluation.planner`). It may import :mod:`fv_sb3.env` and the root modules only: no
learner, no torch.
"""
