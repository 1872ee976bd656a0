"""Shared fixtures."""

from __future__ import annotations

import pytest
import torch as th


@pytest.fixture
def one_torch_thread():
    """One torch thread, as the suite's processes run (``TrainConfig.torch_threads``: two threads make these small updates many times slower)."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
