"""MAVLink payloads decoded fast: in bulk with numpy, or one by one without a second CRC pass.

:func:`payload_dtype` lays a message's payload out as pymavlink's generated class packs it
(its ``unpacker`` format, fields in wire order, named as pymavlink names them), and
:func:`decode_payloads` reads the payloads of many frames of one type at once from the bytes
they lie in (a tlog chunk). :class:`FastDecoder` is pymavlink's ``MAVLink.decode`` for a
chosen set of types, for frames whose CRC was already checked (by
:func:`locus_mavlink.tlog.split_records`) and that carry no signature to verify (a log has
no key): the messages it returns equal pymavlink's.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable

import numpy as np

from locus_mavlink.codec import mavlink as M
from locus_mavlink.tlog import MAGIC_V2

__all__ = ["FastDecoder", "decode_payloads", "payload_dtype"]


class FastDecoder:
    """pymavlink's ``MAVLink.decode`` for the needed types, without its second CRC pass
    (the scanner checked it) and without signing (a log replay has no key)."""

    __slots__ = ("plans",)

    def __init__(self, types: Iterable[str]):
        names = set(types)
        self.plans: dict[int, tuple] = {}
        for mid, cls in M.mavlink_map.items():
            if cls.msgname not in names:
                continue
            simple = sum(cls.lengths) == len(cls.lengths)
            probe = self._arrange(cls.unpacker.unpack(bytes(cls.unpacker.size)), tuple(cls.orders),
                                  simple, tuple(cls.lengths))
            strings = tuple(i for i, x in enumerate(probe) if isinstance(x, bytes))
            self.plans[mid] = (cls, cls.unpacker.unpack, cls.unpacker.size, tuple(cls.orders),
                               simple, tuple(cls.lengths), strings)

    @staticmethod
    def _arrange(t: tuple, orders: tuple, simple: bool, lengths: tuple) -> list:
        """The unpacked payload in the message's field order (arrays as lists)."""
        if simple:
            return [t[o] for o in orders]
        tlist = []
        for order in orders:
            ln = lengths[order]
            tip = sum(lengths[:order])
            fld = t[tip]
            tlist.append(fld if ln == 1 or isinstance(fld, bytes) else list(t[tip:tip + ln]))
        return tlist

    def wants(self, msgid: int) -> bool:
        return msgid in self.plans

    def decode(self, msgid: int, frame: bytes):
        cls, unpack, csize, orders, simple, lengths, strings = self.plans[msgid]
        if frame[0] == MAGIC_V2:
            hlen = 10
            incompat, compat, seq, src, comp = frame[2], frame[3], frame[4], frame[5], frame[6]
            sig = 13 if incompat & 1 else 0
        else:
            hlen = 6
            incompat = compat = 0
            seq, src, comp = frame[2], frame[3], frame[4]
            sig = 0
        mlen = frame[1]
        mbuf = frame[hlen:hlen + mlen]
        if mlen < csize:
            mbuf = mbuf + bytes(csize - mlen)
        elif mlen > csize:
            mbuf = mbuf[:csize]
        t = unpack(mbuf)
        tlist = [t[o] for o in orders] if simple else self._arrange(t, orders, simple, lengths)
        for i in strings:  # terminate the strings
            tlist[i] = tlist[i].rstrip(b"\x00")
        m = cls(*tlist)
        m._signed = False
        m._msgbuf = buf = bytearray(frame)
        m._payload = buf[6:len(frame) - 2 - sig]
        m._crc = frame[-2 - sig] | (frame[-1 - sig] << 8)
        m._header = M.MAVLink_header(msgid, incompat, compat, mlen, seq, src, comp)
        return m


_NUMPY_CODES = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4",
                "Q": "<u8", "q": "<i8", "f": "<f4", "d": "<f8"}


@functools.cache
def payload_dtype(msgid: int) -> np.dtype:
    """A message's payload as it lies on the wire, as a numpy record type.

    The layout is pymavlink's (its ``unpacker`` format, fields in wire order, named as
    pymavlink names them; ``char[N]`` as ``SN``, arrays as sub-arrays).

    Raises:
        KeyError: the dialect does not know ``msgid``.
    """
    cls = M.mavlink_map[msgid]
    tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    fields: list[tuple] = []
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        k = int(count or 1)
        if code == "s":
            fields.append((name, f"S{k}"))
        else:
            fields.append((name, _NUMPY_CODES[code]) if k == 1 else (name, _NUMPY_CODES[code], (k,)))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:  # pragma: no cover - a format this does not read
        raise ValueError(f"{cls.msgname}: cannot lay out {cls.unpacker.format!r}")
    return dtype


def decode_payloads(data: np.ndarray, starts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The payloads of many frames of one message type at once.

    As pymavlink reads them: a MAVLink 2 payload truncated of its trailing zero bytes is
    zero-extended, a longer one (a newer dialect's extensions) is cut to the known size.

    Args:
        data: the bytes the frames lie in (uint8).
        starts: where each frame's magic byte is.
        dtype: the payload's layout (:func:`payload_dtype`).

    Returns:
        one record per frame.
    """
    size = dtype.itemsize
    starts = np.asarray(starts, dtype=np.int64)
    hlen = np.where(data[starts] == MAGIC_V2, 10, 6)
    plen = data[starts + 1]
    k = np.arange(size)
    idx = (starts + hlen)[:, None] + k
    np.minimum(idx, len(data) - 1, out=idx)  # bytes past the payload are zeroed below
    raw = data[idx]
    raw[k >= plen[:, None]] = 0
    return raw.view(dtype).reshape(-1)
