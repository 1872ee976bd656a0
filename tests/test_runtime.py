"""Process settings of the suite's own entry points and workers."""

from __future__ import annotations

import platform

import pytest

from fv_sb3.runtime import configure_process, keep_freed_memory


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the allocator setting is glibc's")
def test_keep_freed_memory_is_taken_by_glibc():
    assert keep_freed_memory() is True


def test_configure_process_sets_torch_threads():
    import torch as th

    before = th.get_num_threads()
    try:
        configure_process(torch_threads=1)
        assert th.get_num_threads() == 1
    finally:
        th.set_num_threads(before)
