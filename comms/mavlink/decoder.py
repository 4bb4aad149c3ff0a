"""The one robust MAVLink decoder: bytes in, messages out, bad data counted, never raising.

    dec = MavDecoder()                  # UDP: every datagram is parsed on its own
    msgs = dec.decode(datagram)         # good messages only; dec.stats counts the rest
    tcp = MavDecoder(stream=True)       # TCP / serial: a frame split across reads is kept
    tcp.reset()                         # e.g. when the stream reconnects

Datagram mode resets the parser after every datagram, so garbage or a truncated frame in one
datagram can never swallow the start of the next (a wrong length byte would otherwise make
pymavlink wait for bytes that belong to the next packet). Stream mode keeps a partial frame for
the next call. pymavlink's parser is third-party code: any exception it raises is caught,
counted and the parser is reset.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from types import ModuleType

log = logging.getLogger(__name__)

__all__ = ["DecodeStats", "MavDecoder", "bad_data_reason"]


@dataclass
class DecodeStats:
    """Counters of what arrived on one link."""

    datagrams: int = 0
    """Calls of ``decode`` with at least one byte (datagrams, or reads of a stream)."""
    messages: int = 0
    """Good messages returned."""
    bad_data: int = 0
    """Bad chunks: garbage bytes, wrong CRC, bad flags (one per chunk)."""
    unknown: int = 0
    """Well-formed messages of ids the dialect does not know (returned, as pymavlink's
    ``MAVLink_unknown`` objects, so a recorder keeps them; handlers ignore their type)."""
    truncated: int = 0
    """Datagrams ending in an incomplete frame (datagram mode only)."""
    errors: int = 0
    """Exceptions raised by the parser (caught; the parser was reset)."""
    reasons: dict[str, int] = field(default_factory=dict)
    """bad_data and errors by reason (see ``bad_data_reason``; exceptions by class name)."""


def bad_data_reason(text: str) -> str:
    """A short key for pymavlink's BAD_DATA reason text."""
    t = text.lower()
    if "crc" in t:
        return "crc"
    if "unknown mavlink message id" in t:
        return "unknown_msgid"
    if "prefix" in t:
        return "bad_prefix"
    if "incompat" in t:
        return "bad_flags"
    if "signature" in t:
        return "signature"
    return "other"


class MavDecoder:
    """A pymavlink parser (robust mode) of one link, with its counters."""

    def __init__(self, mavlink: ModuleType | None = None, stream: bool = False) -> None:
        if mavlink is None:
            # local: the generated dialect takes ~0.5 s to import; importing comms.mavlink for
            # its mode tables or enums must not pay for it
            from ..dialect import load_mavlink
            mavlink = load_mavlink()
        self.mavlink = mavlink
        self.stream = stream
        self.stats = DecodeStats()
        self.mav = self._new_parser()

    def _new_parser(self):
        mav = self.mavlink.MAVLink(None)
        mav.robust_parsing = True
        return mav

    def reset(self) -> None:
        """Forget any partial frame (in place: cheaper than a new parser, once per datagram)."""
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = self.mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def _count(self, reason: str) -> None:
        r = self.stats.reasons
        r[reason] = r.get(reason, 0) + 1

    def decode(self, data: bytes) -> list:
        """The good messages in ``data`` (bytes of one datagram, or the next bytes of a stream)."""
        if not data:
            return []
        st = self.stats
        st.datagrams += 1
        try:
            msgs = self.mav.parse_buffer(bytes(data)) or []
        except Exception as exc:  # third-party parser: never let it kill the link
            st.errors += 1
            self._count(type(exc).__name__)
            if st.errors == 1 or st.errors % 1000 == 0:
                log.warning("MAVLink parser error (%d so far): %s", st.errors, exc)
            self.mav = self._new_parser()  # its state is unknown after an exception
            return []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                st.bad_data += 1
                self._count(bad_data_reason(str(getattr(m, "reason", ""))))
            else:
                if m.get_type().startswith("UNKNOWN_"):
                    st.unknown += 1
                out.append(m)
        if not self.stream:
            if self.mav.buf_len() > 0:
                st.truncated += 1
            self.reset()
        st.messages += len(out)
        return out
