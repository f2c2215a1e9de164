"""The one MAVLink frame parser of every link: bytes in, messages and counts out.

Theory of operation
-------------------
A :class:`FrameParser` wraps one pymavlink codec with robust parsing and does no I/O: the
caller reads bytes from wherever they come (a UDP datagram, a TCP or serial stream, a
memory buffer) and hands them to :meth:`FrameParser.feed`, which returns the messages
decoded and what this read counted (:class:`ParseCounts`). Malformed input never raises: it
is counted as bad data and the parser resynchronises.

Three kinds of frame are not returned, and each is counted once:

* bad data: garbage, a frame with a bad CRC, a message id the dialect does not know, a cut
  frame (for datagrams, a frame never spans two, so a tail left at the end of a datagram is
  bad data and is dropped);
* with a signing key, an unsigned frame (``rejected_unsigned``);
* with a signing key, a signed frame whose signature or timestamp fails
  (``rejected_bad_signature``).

pymavlink hands a refused frame back as ``BAD_DATA`` and counts it in its signing counters
(see :func:`locus_mavlink.codec.signing_rejections` for how those overlap); the parser
reads them by difference, so a frame refused for signing is never also counted as bad data.

One parser per stream: a TCP client or a serial port keeps its partial frame between
reads. Datagram links share one parser (each datagram is whole).
"""

from __future__ import annotations

from dataclasses import dataclass

from locus_mavlink.codec import mavlink, new_codec

__all__ = ["FrameParser", "LinkStats", "ParseCounts"]


@dataclass(slots=True)
class ParseCounts:
    """What one :meth:`FrameParser.feed` found (or a parser's running totals).

    Attributes:
        frames: messages decoded and returned.
        bad_data: malformed stretches (garbage, bad CRC, unknown id, a datagram's cut tail).
        rejected_unsigned: unsigned frames refused (signing key set).
        rejected_bad_signature: signed frames whose signature or timestamp failed.
    """

    frames: int = 0
    bad_data: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0

    def add(self, other: ParseCounts) -> None:
        self.frames += other.frames
        self.bad_data += other.bad_data
        self.rejected_unsigned += other.rejected_unsigned
        self.rejected_bad_signature += other.rejected_bad_signature


@dataclass
class LinkStats:
    """Counters of one link or endpoint (frames and messages, since it opened)."""

    frames_in: int = 0
    frames_out: int = 0
    bad_data: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0

    def add(self, counts: ParseCounts) -> None:
        """Add what one read parsed (several parsers may share one link's counters)."""
        self.frames_in += counts.frames
        self.bad_data += counts.bad_data
        self.rejected_unsigned += counts.rejected_unsigned
        self.rejected_bad_signature += counts.rejected_bad_signature


def _refuse_unsigned(_mav, _msg_id) -> bool:
    return False  # count every unverified frame as a reject, none is let through


class FrameParser:
    """Incremental MAVLink 1/2 parser (ArduPilot dialect) of one stream or datagram link.

    Args:
        key: MAVLink 2 signing key: with one, only frames with a valid signature pass.
        datagrams: each :meth:`feed` is one whole datagram (UDP): a partial frame left at
            its end is bad data and is dropped, not kept for the next.

    Attributes:
        totals: running counts since the parser was made.
    """

    def __init__(self, key: bytes | None = None, *, datagrams: bool = False):
        self.key = key
        self.datagrams = datagrams
        self.totals = ParseCounts()
        self._codec = self._new_codec()

    def _new_codec(self, signing=None) -> mavlink.MAVLink:
        codec = new_codec(0, 0, self.key)
        if self.key is not None:
            if signing is not None:  # keep replay protection and counters across a reset
                codec.signing = signing
            codec.signing.sign_outgoing = False  # a parser sends nothing
            codec.signing.allow_unsigned_callback = _refuse_unsigned
        return codec

    def _reset(self) -> None:
        """Forget a partial frame (after an error, or a datagram's cut tail), keeping the
        signing state: a fresh codec, not pymavlink's private buffer fields."""
        self._codec = self._new_codec(self._codec.signing)

    @property
    def signing(self):
        """pymavlink's signing state of this parser (key, stream timestamps, counters)."""
        return self._codec.signing

    def buffered(self) -> int:
        """Bytes of a partial frame kept for the next :meth:`feed`."""
        return self._codec.buf_len()

    def feed(self, data: bytes) -> tuple[list, ParseCounts]:
        """Parse ``data``.

        Returns:
            The messages decoded (pymavlink message objects, in order) and what this read
            counted; :attr:`totals` grows by the same counts.
        """
        codec = self._codec
        signing = codec.signing
        # signing_rejections() by hand: this runs once per datagram
        reject0, badsig0 = signing.reject_count, signing.badsig_count
        try:
            msgs = codec.parse_buffer(data)
        except Exception:  # pymavlink can still raise on pathological input
            msgs = False
        badsig = signing.badsig_count - badsig0
        unsigned = signing.reject_count - reject0 - badsig
        bad = 0
        if msgs is False:
            good = []
            bad = 1
            self._reset()
        else:
            good = msgs or []
            rejected = unsigned + badsig
            for m in good:
                if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_msgId() < 0:
                    break
            else:  # the usual case: every message is good
                rejected = -1
            if rejected >= 0:
                kept = []
                for m in good:
                    if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_msgId() < 0:
                        if rejected > 0:  # pymavlink hands a rejected frame back as BAD_DATA
                            rejected -= 1
                        else:
                            bad += 1
                    else:
                        kept.append(m)
                good = kept
            if self.datagrams and codec.buf_len():  # a frame never spans datagrams
                bad += 1
                self._reset()
        counts = ParseCounts(len(good), bad, unsigned, badsig)
        t = self.totals
        t.frames += counts.frames
        t.bad_data += bad
        t.rejected_unsigned += unsigned
        t.rejected_bad_signature += badsig
        return good, counts
