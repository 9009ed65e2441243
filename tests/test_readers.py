"""The readers of cached outputs (issue #33, item 2): what one call reads, and the extremes.

:func:`orchestrator.core.master.slot_reader` reads many cached values in one go (one C call
per buffer); :func:`orchestrator.core.observer.reader_of` gives an observer the master's
reader, or one through ``value`` for a stand-in master; the recorder's per-interval extremes
read through it must be those of the loop they replaced, NaN, infinities and signed zeros
included.
"""

from __future__ import annotations

import ctypes
import math
from types import SimpleNamespace

import pytest

from orchestrator.core.master import slot_reader
from orchestrator.core.observer import reader_of
from orchestrator.core.recorder import MemoryRecorder


def _buffer(*values, ctype=ctypes.c_double):
    return (ctype * len(values))(*values)


def test_a_reader_of_one_buffer_reads_its_slots_in_order():
    buf = _buffer(1.0, 2.0, 3.0, 4.0)
    read = slot_reader([(buf, 3), (buf, 0), (buf, 2)])
    assert read() == (4.0, 1.0, 3.0)
    buf[0] = -7.5  # read at the call: the buffer's values now
    assert read() == (4.0, -7.5, 3.0)


@pytest.mark.parametrize("n_buffers", [1, 2, 3, 4])
def test_a_reader_of_several_buffers_gives_one_tuple(n_buffers):
    buffers = [_buffer(*(10.0 * b + i for i in range(5))) for b in range(n_buffers)]
    slots = [(buffers[b], p) for b in range(n_buffers) for p in (4, 1)]
    slots += [(buffers[0], 2)]  # a buffer again, after the others
    read = slot_reader(slots)
    assert read() == tuple(buf[p] for buf, p in slots)
    assert type(read()) is tuple


def test_a_reader_of_one_value_and_of_none():
    buf = _buffer(5, 6, ctype=ctypes.c_int)
    assert slot_reader([(buf, 1)])() == (6,)
    assert slot_reader([])() == ()


def test_reader_of_a_stand_in_reads_through_value_in_order():
    seen = []

    def value(column):
        seen.append(column)
        return {"a.x": 1.0, "b.y": 2.0}[column]

    read = reader_of(SimpleNamespace(value=value), ["b.y", "a.x"])
    assert read() == (2.0, 1.0) and seen == ["b.y", "a.x"]


def test_reader_of_uses_the_masters_own_reader():
    made = []
    master = SimpleNamespace(value=None, reader=lambda cols: made.append(list(cols)) or tuple)
    assert reader_of(master, ("a.x",))() == ()
    assert made == [["a.x"]]


def _extremes_as_before(values_per_point, every):
    """The recorder's extremes by the loop it had before the readers (the reference)."""
    n = len(values_per_point[0])
    lo, hi, nan = [math.inf] * n, [-math.inf] * n, [False] * n
    rows = []
    for k, values in enumerate(values_per_point):
        for i, v in enumerate(values):
            if v < lo[i]:
                lo[i] = v
            if v > hi[i]:
                hi[i] = v
            if v != v:
                nan[i] = True
        if k % every == 0:
            row = []
            for lo_i, hi_i, nan_i in zip(lo, hi, nan):
                row += [math.nan if nan_i else lo_i, math.nan if nan_i else hi_i]
            rows.append(row)
            lo, hi, nan = [math.inf] * n, [-math.inf] * n, [False] * n
    return rows


def _same(a, b):
    return len(a) == len(b) and all(
        (x != x and y != y) or (x == y and math.copysign(1.0, x) == math.copysign(1.0, y))
        for x, y in zip(a, b))


def test_the_extremes_are_those_of_the_loop_they_replaced():
    inf, nan = math.inf, math.nan
    points = [(0.0, 1.0), (-0.0, 2.0), (0.0, nan), (3.0, -1.0), (inf, -inf), (-inf, 0.5),
              (nan, nan), (2.0, -0.0), (-0.0, 0.0), (1.0, 1.0), (inf, 4.0), (-2.0, -inf)]
    columns = ["c.a", "c.b"]
    every = 3
    rec = MemoryRecorder(every=every, extremes=columns)
    rec.start(None, columns)
    for k, values in enumerate(points):
        current = dict(zip(columns, values))
        master = SimpleNamespace(value=current.__getitem__,
                                 row=lambda current=current: [current[c] for c in columns])
        rec.observe(k, float(k), master)
    width = len(rec.columns)
    rows = [list(rec.data[r * width:(r + 1) * width]) for r in range(rec.n_rows)]
    expected = _extremes_as_before(points, every)
    assert len(rows) == len(expected)
    for row, want in zip(rows, expected):
        assert _same(row[1 + len(columns):], want), (row, want)
