"""Who holds which landmark: the team's ownership registers and the messages' encoding.

Every landmark l has one register ``reg[l] = version * BASE + holder`` (int64): the
version counts the hand-overs of l, holder is the holder's index in the team. Registers
only grow: a process that learns a larger register for l takes it (``merge`` is an
element-wise maximum, so merges commute and repeat harmlessly), and the holder of l is the
holder of its largest register, the same for everyone who has heard it. An agent writes
``reg[l] + BASE`` (version + 1) with a new holder only when it receives l (an accepted
offer), when it learns that its offer was accepted, or when it takes a departed agent's l;
it never deletes a register. Hence, at any instant, exactly one holder per landmark (ties
are impossible between two registers that are equal, and two unequal ones are ordered).
Pure numpy; no transport.
"""

from __future__ import annotations

import json
import zlib

import numpy as np

from covplan.errors import CovplanError

BASE = 1024  # the largest team (holder indices 0..BASE-1)


class WireError(CovplanError):
    """A message that is not covplan's (or of another version): ignored by the receiver."""


def initial(owner: np.ndarray) -> np.ndarray:
    """(M,) int64 registers of the initial assignment: version 0, holder owner[l]."""
    return np.asarray(owner, dtype=np.int64).copy()


def holder(reg: np.ndarray) -> np.ndarray:
    return reg % BASE


def version(reg: np.ndarray) -> np.ndarray:
    return reg // BASE


def handed(reg: np.ndarray, to: int) -> np.ndarray:
    """The registers of these landmarks once handed to agent ``to`` (version + 1)."""
    return (version(reg) + 1) * BASE + to


def merge(reg: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Take the larger register per landmark, in place; returns the (M,) bool changed."""
    changed = other > reg
    np.maximum(reg, other, out=reg)
    return changed


def pack(header: dict, *arrays: np.ndarray) -> bytes:
    """A message: a JSON header line (with the arrays' dtypes and lengths) and the arrays'
    bytes, in order."""
    h = dict(header)
    h["_arrays"] = [[a.dtype.str, int(a.size)] for a in arrays]
    return json.dumps(h, separators=(",", ":")).encode() + b"\n" + b"".join(
        np.ascontiguousarray(a).tobytes() for a in arrays)


def sender(h: dict, n: int) -> int | None:
    """The team index a message's header names as its sender ("i"), or None when it names
    none of the team's n agents (a message not to be taken)."""
    k = h.get("i")
    return k if isinstance(k, int) and not isinstance(k, bool) and 0 <= k < n else None


def unpack(data: bytes) -> tuple[dict, list[np.ndarray]]:
    try:
        cut = data.index(b"\n")
        h = json.loads(data[:cut])
        out, at = [], cut + 1
        for dt, n in h.pop("_arrays", []):
            d = np.dtype(dt)
            out.append(np.frombuffer(data, dtype=d, count=n, offset=at).copy())
            at += d.itemsize * n
    except (ValueError, TypeError, KeyError) as exc:
        raise WireError(f"not a covplan message: {exc}") from None
    if at != len(data):
        raise WireError("not a covplan message: trailing bytes")
    return h, out


def merge_at(reg: np.ndarray, idx: np.ndarray, vals: np.ndarray) -> np.ndarray:
    """Merge registers vals of landmarks idx (unique) into reg in place (the larger per
    landmark); returns the (K,) bool changed. merge_at(reg, arange(M), other) is merge."""
    changed = vals > reg[idx]
    reg[idx[changed]] = vals[changed]
    return changed


def set_message(header: dict, reg: np.ndarray, since: np.ndarray | None) -> bytes:
    """A set message: every register (since None: a full state, zlib-compressed) or those that
    differ from ``since`` (a delta: landmark indices int32, registers int64)."""
    if since is None:
        z = np.frombuffer(zlib.compress(np.ascontiguousarray(reg, dtype="<i8").tobytes(), 1),
                          dtype=np.uint8)
        return pack({**header, "full": True}, z)
    idx = np.flatnonzero(reg != since)
    return pack({**header, "full": False}, idx.astype("<i4"), reg[idx].astype("<i8"))


def read_set(data: bytes, m: int) -> tuple[dict, bool, np.ndarray, np.ndarray]:
    """(header, full, landmark indices, registers) of a set message for m landmarks; WireError
    for anything else."""
    h, arrays = unpack(data)
    try:
        if h.get("full") is True and len(arrays) == 1:
            raw = zlib.decompress(arrays[0].tobytes())
            if len(raw) != 8 * m:
                raise WireError(f"a full state of {len(raw) // 8} registers; expected {m}")
            return h, True, np.arange(m), np.frombuffer(raw, dtype="<i8").astype(np.int64)
        if h.get("full") is False and len(arrays) == 2:
            idx, vals = arrays[0].astype(np.int64), arrays[1].astype(np.int64)
            if len(idx) != len(vals) or (len(idx) and (idx.min() < 0 or idx.max() >= m)) or \
                    len(np.unique(idx)) != len(idx):
                raise WireError("a delta with bad landmark indices")
            return h, False, idx, vals
    except zlib.error as exc:
        raise WireError(f"not a covplan set message: {exc}") from None
    raise WireError("not a covplan set message")
