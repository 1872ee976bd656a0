"""Running the suite's jobs on a Ray cluster: jobs and tuning workers as Ray tasks
(:mod:`fv_sb3.launch.ray_tasks`, the Ray executor of :mod:`fv_sb3.scheduler`), run folders packed and
rewritten for nodes that share no filesystem (:mod:`fv_sb3.launch.files`), and a local multi-node cluster
for trying it (:mod:`fv_sb3.launch.cluster`). It may import :mod:`fv_sb3.study`, :mod:`fv_sb3.tuning`,
:mod:`fv_sb3.training` and everything they may; only the scripts' ``--launcher ray`` imports it.
"""
