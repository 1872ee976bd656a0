"""Shared fixtures."""

from __future__ import annotations

import signal

import pytest
import torch as th


def pytest_configure(config):
    """Let the tests that press Ctrl-C reach their processes: a suite started in the background (a shell's
    ``cmd &``) inherits SIGINT ignored, and Python, then every process it starts, keeps it ignored."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


LONGEST_FIRST = ("tests/test_docs_commands.py::test_every_documented_command_runs",)
"""The default suite's longest tests, started first so the other worker's tests run beside them (``-n 2``)."""


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.nodeid not in LONGEST_FIRST)  # a stable sort: the rest keep their order


@pytest.fixture
def one_torch_thread():
    """One torch thread, as the suite's processes run (``TrainConfig.torch_threads``: two threads make these small updates many times
    slower)."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
