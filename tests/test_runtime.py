"""The process settings of fv_sb3.runtime: each set inside its block and restored to its previous value."""

from __future__ import annotations

import platform

import pytest
import torch as th

from fv_sb3.runtime import (
    configure_process,
    denormals_flushed,
    flush_denormal,
    keep_freed_memory,
    torch_threads,
)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the allocator setting is glibc's")
def test_keep_freed_memory_is_taken_by_glibc():
    assert keep_freed_memory() is True


@pytest.mark.parametrize("before", [True, False])
@pytest.mark.parametrize("inside", [True, False])
def test_flush_denormal_restores_the_previous_mode(before, inside):
    if not th.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush denormals")
    th.set_flush_denormal(before)
    try:
        with flush_denormal(inside) as active:
            assert active is inside and denormals_flushed() is inside
        assert denormals_flushed() is before
    finally:
        th.set_flush_denormal(False)


@pytest.mark.parametrize("n", [1, None])
def test_torch_threads_restores_the_previous_count(n):
    before = th.get_num_threads()
    try:
        th.set_num_threads(2)
        with torch_threads(n):
            assert th.get_num_threads() == (2 if n is None else n)
        assert th.get_num_threads() == 2
    finally:
        th.set_num_threads(before)


def test_configure_process_sets_torch_threads():
    before = th.get_num_threads()
    try:
        configure_process(torch_threads=1)
        assert th.get_num_threads() == 1
    finally:
        th.set_num_threads(before)
