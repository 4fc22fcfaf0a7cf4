"""MAVLink 2 frames for the fuzz tests of both sides (the offboard link and the SITL's
wire): a frame with a right CRC around any payload, and a strategy that mutates valid
frames."""

from __future__ import annotations

import os
import struct

from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as ml

# the mutations of a valid frame (``mutated``); "incompat" sets MAVLink 2 incompat flags
MUTATIONS = ("same", "bitflip", "cut", "extend", "insert", "delete", "length", "crc", "msgid",
             "incompat", "glue", "random", "empty")  # fmt: skip


def frame(
    msg_id: int,
    payload: bytes,
    *,
    sys: int,
    comp: int,
    seq: int = 0,
    incompat: int = 0,
    crc_extra: int | None = None,
) -> bytes:
    """A MAVLink 2 frame around ``payload`` whose CRC is right for ``msg_id`` (with its
    dialect's CRC_EXTRA, or ``crc_extra`` for an id the dialect lacks)."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), incompat, 0, seq, sys, comp, msg_id & 0xFFFF, msg_id >> 16
    )
    extra = ml.mavlink_map[msg_id].crc_extra if msg_id in ml.mavlink_map else (crc_extra or 0)
    crc = ml.x25crc(header[1:] + payload)
    crc.accumulate(bytes([extra]))
    return header + payload + struct.pack("<H", crc.crc)


@st.composite
def mutated(
    draw: st.DrawFn,
    frames: st.SearchStrategy[bytes],
    unknown_ids: st.SearchStrategy[int],
    kinds: tuple[str, ...] = MUTATIONS,
) -> bytes:
    """A frame of ``frames`` mutated: bit flips, cut, extended, bytes inserted or deleted,
    length field changed, CRC broken, message id changed to a known one or one of
    ``unknown_ids`` (CRC kept right), incompat flags, two frames glued; or random bytes,
    or nothing (one of ``kinds``)."""
    base = bytearray(draw(frames))
    kind = draw(st.sampled_from(kinds))
    n = len(base)
    if kind == "bitflip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, n - 1))
            base[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "cut":
        base = base[: draw(st.integers(1, n - 1))]
    elif kind == "extend":
        base += draw(st.binary(min_size=1, max_size=64))
    elif kind == "insert":
        i = draw(st.integers(0, n))
        base[i:i] = draw(st.binary(min_size=1, max_size=8))
    elif kind == "delete":
        i = draw(st.integers(0, n - 1))
        del base[i : i + draw(st.integers(1, 8))]
    elif kind == "length":
        base[1] = draw(st.integers(0, 255))
    elif kind == "crc":
        base[-draw(st.integers(1, 2))] ^= draw(st.integers(1, 255))
    elif kind == "msgid":
        msg_id = draw(st.one_of(st.sampled_from(sorted(ml.mavlink_map)), unknown_ids))
        base = bytearray(frame(msg_id, bytes(base[10:-2]), sys=base[5], comp=base[6]))
    elif kind == "incompat":
        base[2] = draw(st.integers(1, 255))
    elif kind == "glue":
        base += draw(frames)
    elif kind == "random":
        base = bytearray(draw(st.binary(min_size=1, max_size=1400)))
    elif kind == "empty":
        base = bytearray()
    return bytes(base)
