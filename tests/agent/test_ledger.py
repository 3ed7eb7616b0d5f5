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


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3)), max_size=4),
                min_size=1, max_size=8), st.lists(st.booleans(), min_size=8, max_size=8))
def test_deltas_lost_in_any_number_heal_at_the_next_full_state(writes, heard):
    """A writer's registers only grow; it sends a delta after each change. A receiver that
    hears any subset of the deltas never holds a register the writer did not write, and once
    it hears a full state it holds exactly the writer's registers."""
    reg = ledger.initial(np.array([0, 1, 2, 0, 1, 2]))
    published = reg.copy()
    mine = reg.copy()
    for step, changes in enumerate(writes):
        for lm, to in changes:
            reg[lm] = max(reg[lm], int(ledger.handed(reg[[lm]], to)[0]))
        msg = ledger.set_message({"i": 0}, reg, published)
        published = reg.copy()
        if heard[step % len(heard)]:
            _h, full, idx, vals = ledger.read_set(msg, 6)
            assert not full
            ledger.merge_at(mine, idx, vals)
        assert (mine <= reg).all()  # nothing the writer does not hold
    _h, full, idx, vals = ledger.read_set(ledger.set_message({"i": 0}, reg, None), 6)
    assert full
    ledger.merge_at(mine, idx, vals)
    assert np.array_equal(mine, reg)


def test_set_messages_that_are_not_covplans_are_refused():
    reg = ledger.initial(np.arange(4) % 2)
    for bad in (pack({"full": True}, np.frombuffer(b"not zlib", np.uint8)),
                ledger.set_message({}, reg, None).replace(b'"full":true', b'"full":1'),
                pack({"full": False}, np.array([7], dtype="<i4"), np.array([1], dtype="<i8")),
                pack({"full": False}, np.array([1, 1], dtype="<i4"), np.array([1, 2], dtype="<i8"))):
        with pytest.raises(WireError):
            ledger.read_set(bad, 4)
    with pytest.raises(WireError):  # a full state of another size
        ledger.read_set(ledger.set_message({}, reg, None), 5)
