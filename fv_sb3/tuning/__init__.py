"""Optuna tuning of the reward weights (Table II, eq. 3) and of PPO, used by ``hpo/tune_reward.py``
(rl-baselines3-zoo's ``--optimize``, as a script of its own)::

    python hpo/tune_reward.py --trials 50 --n-jobs 2

- :mod:`~fv_sb3.tuning.space`: the search space, pure sampler functions of a trial
  (:func:`sample_reward_params`, :func:`sample_ppo_params`) and the paper's defaults as trial 0.
- :mod:`~fv_sb3.tuning.settings`: what a trial does (:class:`TuneSettings`), the objectives, the
  default study name.
- :mod:`~fv_sb3.tuning.objective`: :class:`Objective`: train seeds with the sampled reward, score under
  the default reward on held-out env seeds ``TUNING_SEED_BASE + i`` (:mod:`fv_sb3.env.layout`).
- :mod:`~fv_sb3.tuning.storage`: the ``--storage`` URL checked before any work, the RDB storage, study
  creation that survives several processes creating one database at once.
- :mod:`~fv_sb3.tuning.study`: samplers, pruners, worker processes, :func:`run_study`.
- :mod:`~fv_sb3.tuning.outputs`: ``best.yaml``, ``trials.csv``, plots, ``summary.md``, ``invocations.json``.

It may import :mod:`fv_sb3.training` and the rooms below it (env, marl, evaluation, deploy) and the root
modules; only the launchers (:mod:`fv_sb3.launch`) and the scripts import it.
"""

from fv_sb3.tuning.objective import DefaultRewardEvalCallback, Objective, ObjectiveFactory
from fv_sb3.tuning.outputs import record_invocation, trial_yaml, write_outputs
from fv_sb3.tuning.settings import (
    MULTI_OBJECTIVE,
    OBJECTIVES,
    STUDY_VERSION,
    TRIAL_SEED_BASE,
    TuneSettings,
    default_study_name,
)
from fv_sb3.tuning.space import (
    DEFAULT_PARAMS,
    REWARD_SPACE,
    default_trial_params,
    sample_ppo_params,
    sample_reward_params,
)
from fv_sb3.tuning.storage import (
    STORAGE_ALLOWED,
    StorageError,
    check_study_env,
    create_study,
    default_storage,
    make_storage,
    shown_url,
    storage_problem,
)
from fv_sb3.tuning.study import (
    PRUNERS,
    SAMPLERS,
    StopAtTotal,
    StudySpec,
    count_finished,
    defaults_trials,
    fail_lost_trials,
    make_pruner,
    make_sampler,
    run_study,
    setup_process,
    worker_main,
)

__all__ = [
    "DEFAULT_PARAMS", "MULTI_OBJECTIVE", "OBJECTIVES", "PRUNERS", "REWARD_SPACE", "SAMPLERS", "STORAGE_ALLOWED",
    "STUDY_VERSION", "TRIAL_SEED_BASE", "DefaultRewardEvalCallback", "Objective", "ObjectiveFactory", "StopAtTotal",
    "StorageError", "StudySpec", "TuneSettings", "check_study_env", "count_finished", "create_study", "default_storage",
    "default_study_name", "default_trial_params", "defaults_trials", "fail_lost_trials", "make_pruner", "make_sampler", "make_storage",
    "record_invocation", "run_study", "sample_ppo_params", "sample_reward_params", "setup_process", "shown_url",
    "storage_problem", "trial_yaml", "worker_main", "write_outputs",
]
