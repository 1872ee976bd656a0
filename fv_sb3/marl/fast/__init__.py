"""The fast path: SB3's PPO and MaskablePPO with the same math and the same floats, with less overhead
(measured in ``docs/performance.md``).

The reference path is plain SB3 (:mod:`fv_sb3.marl.algorithms`); this package holds every speed-up, each
exact by construction and tested against the piece it replaces:

- :mod:`~fv_sb3.marl.fast.mlp_grad`: the actor's and critic's ReLU MLPs without ``nn.Module`` calls or autograd;
- :mod:`~fv_sb3.marl.fast.ppo_grad`: the gradient of PPO's plain loss by hand, in autograd's order;
- :mod:`~fv_sb3.marl.fast.flat_adam`: torch's Adam on one flat buffer per parameter group;
- :mod:`~fv_sb3.marl.fast.scripted`: each epoch's minibatches in TorchScript;
- :mod:`~fv_sb3.marl.fast.algorithms`: the rollout and update loops that use them
  (:class:`FastOnPolicyMixin`), with the rollout's values computed after its last step.

``TrainConfig(fast=False)`` (``--no-fast`` on the scripts) trains with SB3's own loops instead.
"""

from fv_sb3.marl.fast.algorithms import (
    FastCTDEMaskablePPO,
    FastCTDEPPO,
    FastCTDERecurrentPPO,
    FastOnPolicyMixin,
)

__all__ = ["FastCTDEMaskablePPO", "FastCTDEPPO", "FastCTDERecurrentPPO", "FastOnPolicyMixin"]
