"""FieldVision-SB3: multi-drone network-aware computation offloading (PettingZoo) and CTDE learning on SB3."""

from __future__ import annotations

from typing import Any

__all__ = ["load_model"]


def load_model(path: Any, env: Any = None, device: str = "cpu", fast: bool = False) -> Any:
    """Load any model saved by :func:`fv_sb3.training.session.train` (MAPPO, IPPO, CPPO, masked, LSTM); imports SB3 lazily.

    :param fast: load it into the fast path's class (to go on training), else SB3's plain one
    """
    from fv_sb3.marl.saved_models import load_model as _load

    return _load(path, env=env, device=device, fast=fast)
