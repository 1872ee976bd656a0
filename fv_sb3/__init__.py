"""FieldVision-SB3: multi-drone network-aware computation offloading (PettingZoo) and CTDE learning on SB3."""

from __future__ import annotations

from typing import Any

__all__ = ["load_model"]


def load_model(path: Any, env: Any = None, device: str = "cpu") -> Any:
    """Load any model saved by :func:`fv_sb3.train.train` (MAPPO, IPPO, CPPO, masked, LSTM); imports SB3 lazily."""
    from fv_sb3.train import load_model as _load

    return _load(path, env=env, device=device)
