"""The learners: the parameter-sharing VecEnv over the simulator, the CTDE policies (MAPPO, IPPO, CPPO and
the masked and recurrent variants), their PPO algorithm classes, the optional fast path (:mod:`fv_sb3.marl.fast`),
the per-method hyperparameter files and their schema (:mod:`fv_sb3.marl.hyperparams`), and loading saved
models (:mod:`fv_sb3.marl.saved_models`). It may import :mod:`fv_sb3.env` and the root modules
(:mod:`fv_sb3.io`, :mod:`fv_sb3.runtime`), and nothing of training, evaluation or the study.
"""
