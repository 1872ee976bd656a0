"""Running saved models outside training: the numpy actor one drone carries
(:mod:`fv_sb3.deploy.actor`, numpy only), saved models behind the evaluation protocol
(:mod:`fv_sb3.deploy.model_policy`), the actor as an ONNX file (:mod:`fv_sb3.deploy.onnx_export`) and that
file run by ONNX Runtime (:mod:`fv_sb3.deploy.onnx_policy`). It may import :mod:`fv_sb3.marl`,
:mod:`fv_sb3.env` and the root modules. This ``__init__`` imports nothing, so that importing the actor
loads numpy alone.
"""
