"""The ownership registers: merges commute, repeat harmlessly, and give one holder each."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from covplan.agent import ledger
from covplan.agent.ledger import WireError, pack, unpack

regs = st.lists(st.tuples(st.integers(0, 5), st.integers(0, 7)), min_size=6, max_size=6).map(
    lambda v: np.array([a * ledger.BASE + b for a, b in v], dtype=np.int64))


@settings(max_examples=60, deadline=None)
@given(st.lists(regs, min_size=1, max_size=5), st.randoms())
def test_merges_in_any_order_agree(views, rnd):
    """Whatever order and repetition the registers are heard in, everyone ends with the same
    holder per landmark: the largest register's."""
    a = np.zeros(6, dtype=np.int64)
    for v in views:
        ledger.merge(a, v)
    order = list(views) * 2
    rnd.shuffle(order)
    b = np.zeros(6, dtype=np.int64)
    for v in order:
        ledger.merge(b, v)
    assert np.array_equal(a, b)
    assert np.array_equal(ledger.holder(a), ledger.holder(np.max(np.stack(views), axis=0)))


def test_a_hand_over_supersedes_the_sender_and_never_goes_back():
    reg = ledger.initial(np.array([0, 0, 1]))
    new = ledger.handed(reg[[0]], 2)  # landmark 0: agent 0 -> agent 2
    sender = reg.copy()
    receiver = reg.copy()
    receiver[0] = new[0]
    assert ledger.merge(sender, receiver).tolist() == [True, False, False]
    assert ledger.holder(sender).tolist() == [2, 0, 1]
    assert ledger.version(sender).tolist() == [1, 0, 0]
    assert not ledger.merge(sender, ledger.initial(np.array([0, 0, 1]))).any()  # old news


def test_messages_round_trip_and_garbage_is_refused():
    h, (a, b) = unpack(pack({"i": 3, "x": [1.5]}, np.arange(4, dtype=np.int32),
                            np.array([2.5, -1.0])))
    assert h == {"i": 3, "x": [1.5]}
    assert a.tolist() == [0, 1, 2, 3] and b.tolist() == [2.5, -1.0]
    for bad in (b"", b"no header", b'{"_arrays": [["<i8", 3]]}\n12', pack({}) + b"x"):
        with pytest.raises(WireError):
            unpack(bad)
