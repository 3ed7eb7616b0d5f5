"""MAVLink 2 message signing: the key, the check of incoming packets, the timestamps kept.

A signed MAVLink 2 packet (incompat flag 0x01) ends with a 13-byte block: link id (1 byte),
timestamp (6 bytes, little-endian, units of 10 us since 2015-01-01 00:00 UTC) and the first
6 bytes of sha256(key + header + payload + crc + link id + timestamp). A receiver accepts a
packet whose signature verifies and whose timestamp is newer than the last one of its stream
(link id, system id, component id); a new stream is accepted up to one minute behind the
receiver's own timestamp.

pymavlink's check (MAVLink.check_signature) records a stream's timestamp *before* comparing
the hash, so one forged packet with a far-future timestamp locks the real stream out.
:class:`Verifier` compares the hash first: only a packet whose signature verifies moves a
timestamp. The last timestamp is kept per key in a small state file
(``$XDG_STATE_HOME/covplan/mavlink-signing.json``, else ``~/.local/state/...``), under a
fingerprint of the key (never the key), with the last timestamp of each stream, so that a
packet recorded in an earlier run is refused in the next.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from covplan.errors import CovplanError

KEY_BYTES = 32
EPOCH_2015 = 1420070400  # s, Unix time of 2015-01-01 00:00 UTC
NEW_STREAM_SLACK = 60 * 100_000  # 10 us units: a new stream may be this far behind us
SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED
UNSIGNED_OK = frozenset({"RADIO_STATUS"})  # as PX4 and ArduPilot: a radio's own reports


class SigningKeyError(CovplanError):
    """A signing key file that cannot be read or does not hold a key (exit 2)."""

    exit_code = 2


def read_key(path: str | Path, what: str) -> bytes:
    """The 32-byte key in ``path``: 32 raw bytes, or 64 hex digits (with or without a final
    newline). SigningKeyError naming ``what`` (the mission key) and the file otherwise; the key
    itself is never in a message."""
    p = Path(path).expanduser()
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{what}: cannot read the signing key file '{p}' "
                              f"({exc.strerror or exc})") from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(f"{what}: the signing key file '{p}' holds {len(data)} bytes; "
                          f"expected the {KEY_BYTES}-byte key (raw, or as {2 * KEY_BYTES} hex "
                          "digits)")


def vehicle_keys(fly: object, names: Iterable[str]) -> dict[str, Path | None]:
    """The signing key file of each named vehicle of a mission's ``fly`` section
    (covplan.mission.Fly): its own (``fly.vehicles.<name>`` or ``fly.spares.<name>``, which
    already fall back to the fleet's), else the fleet's ``fly.signing_key`` (a vehicle named
    only on the command line, e.g. ``--vehicle NAME=CONN``); None: no signing."""
    fleet = getattr(fly, "signing_key", None)
    specs = {**getattr(fly, "spares", {}), **getattr(fly, "vehicles", {})}
    return {n: (getattr(specs[n], "signing_key", None) if n in specs else fleet) for n in names}


def fingerprint(key: bytes) -> str:
    """A name for the key in the state file that does not reveal it."""
    return hashlib.sha256(b"covplan mavlink signing state\0" + key).hexdigest()[:16]


def now_stamp() -> int:
    """The signing clock now: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - EPOCH_2015) * 100_000)


def default_state_path() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "covplan" / "mavlink-signing.json"


def _load(path: Path) -> dict[str, dict]:
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return raw if isinstance(raw, dict) else {}


_STATE_LOCK = threading.Lock()


def load_state(key: bytes, path: Path) -> tuple[int, dict[tuple[int, int, int], int]]:
    """The key's kept timestamp and its streams' (link id, sysid, compid) -> timestamp."""
    with _STATE_LOCK:
        entry = _load(path).get(fingerprint(key))
    if not isinstance(entry, dict):
        return 0, {}
    streams = {}
    for name, t in (entry.get("streams") or {}).items():
        try:
            k = tuple(int(x) for x in name.split(","))
        except ValueError:
            continue
        if len(k) == 3 and isinstance(t, int):
            streams[k] = t
    t = entry.get("timestamp")
    return (t if isinstance(t, int) else 0), streams  # type: ignore[return-value]


def save_state(key: bytes, stamp: int, streams: dict[tuple[int, int, int], int],
               path: Path) -> None:
    """Keep the key's largest timestamps, merged with what is there (temp file + rename)."""
    with _STATE_LOCK:
        state = _load(path)
        fp = fingerprint(key)
        old = state.get(fp) if isinstance(state.get(fp), dict) else {}
        kept = {k: v for k, v in (old.get("streams") or {}).items() if isinstance(v, int)}
        for (a, b, c), t in streams.items():
            name = f"{a},{b},{c}"
            kept[name] = max(t, kept.get(name, -1))
        t0 = old.get("timestamp") if isinstance(old.get("timestamp"), int) else 0
        state[fp] = {"timestamp": max(int(stamp), t0), "streams": dict(sorted(kept.items()))}
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(state, sort_keys=True) + "\n")
        os.replace(tmp, path)


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of a packet whose bytes up to (and with) its timestamp are
    ``signed_part``."""
    return hashlib.sha256(key + signed_part).digest()[:6]


class Verifier:
    """The incoming side of one key: checks each packet, hash first, then its timestamp.

    ``timestamp``: the largest timestamp (10 us units) of a verified packet, of our own
    clock, and of earlier runs (the state file); ``streams``: (link id, sysid, compid) -> the
    last verified timestamp of that stream.
    """

    def __init__(self, key: bytes, state_path: Path | None = None) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError("a MAVLink signing key has 32 bytes")
        self.key = key
        self.state_path = state_path
        saved, streams = load_state(key, state_path) if state_path is not None else (0, {})
        self.timestamp = max(now_stamp(), saved + 1)
        self.streams: dict[tuple[int, int, int], int] = streams
        self.lock = threading.Lock()

    def check(self, buf: bytes) -> str:
        """'' if the packet ``buf`` (a whole MAVLink 2 packet) is signed with the key and
        newer than its stream's last, else why not. Only a packet whose signature verifies
        moves a timestamp."""
        if len(buf) < 10 + 2 + 13 or buf[0] != 0xFD or not buf[2] & SIGNED:
            return "unsigned"
        if not hmac.compare_digest(signature(self.key, bytes(buf[:-6])), bytes(buf[-6:])):
            return "bad signature"
        link_id = buf[-13]
        low, high = struct.unpack("<IH", bytes(buf[-12:-6]))
        stamp = low + (high << 32)
        stream = (int(link_id), int(buf[5]), int(buf[6]))
        with self.lock:
            last = self.streams.get(stream)
            if last is not None and stamp <= last:
                return "replayed (timestamp not newer than its stream's)"
            if last is None and stamp + NEW_STREAM_SLACK < self.timestamp:
                return "replayed (a new stream more than a minute old)"
            self.streams[stream] = stamp
            self.timestamp = max(self.timestamp, stamp)
        return ""

    def save(self, outgoing: int = 0) -> None:
        """Keep max(what was verified, ``outgoing``: our own last timestamp) for next runs."""
        if self.state_path is not None:
            with self.lock:
                streams = dict(self.streams)
            save_state(self.key, max(self.timestamp, outgoing), streams, self.state_path)
