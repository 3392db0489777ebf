"""blas_threads (solvers/_blas.py) is safe when threads overlap (issue 12, item 8)."""
from __future__ import annotations

import threading

import pytest

from meshflight.solvers import _blas as ric


@pytest.fixture
def handles():
    h = ric._blas_handles()
    if not h:
        pytest.skip("no OpenBLAS found to limit")
    set_, get = h[0]
    before = get()
    set_(4)                  # a known starting count (OpenBLAS caps it at its build maximum)
    yield get
    set_(before)


def test_overlapping_blocks_restore_the_count_only_at_the_end(handles):
    get = handles
    start = get()
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def first():                           # enters first, leaves first
        with ric.blas_threads(1):
            a_in.set()
            b_in.wait(5)
        seen["after_a_left"] = get()       # b still inside: the count must stay 1
        a_out.set()

    def second():
        a_in.wait(5)
        with ric.blas_threads(2):
            b_in.set()
            a_out.wait(5)
            seen["inside_b"] = get()
    ts = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(10)
    # while both were active the smallest request (1) held; after the first left, the second's 2
    assert seen["after_a_left"] == min(2, start) and seen["inside_b"] == min(2, start)
    assert get() == start                  # restored when the last block ended
    with ric.blas_threads(1):
        with ric.blas_threads(1):          # re-entrant in one thread
            assert get() == 1
        assert get() == 1
    assert get() == start
