"""Decode one UDP datagram into MAVLink messages, counting (never raising on) bad bytes."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from comms.dialect import load_mavlink

log = logging.getLogger(__name__)
mavlink = load_mavlink()


@dataclass
class DecodeStats:
    """Counters of what arrived on one link."""

    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0
    """Garbage bytes, wrong CRC, unknown message ids, bad flags (one per bad chunk)."""
    truncated: int = 0
    """Datagrams ending in an incomplete packet."""
    errors: int = 0
    """Unexpected decoder exceptions (caught)."""
    reasons: dict[str, int] = field(default_factory=dict)


class DatagramDecoder:
    """A MAVLink parser that treats every datagram on its own (UDP framing) and never raises."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.stats = DecodeStats()

    def _reset(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def decode(self, data: bytes) -> list:
        st = self.stats
        st.datagrams += 1
        out = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # the parser is third-party code: never let it kill the link
            st.errors += 1
            key = type(exc).__name__
            st.reasons[key] = st.reasons.get(key, 0) + 1
            msgs = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                st.bad_data += 1
                reason = str(getattr(m, "reason", "bad data")).split(" ", 1)[0][:40]
                st.reasons[reason] = st.reasons.get(reason, 0) + 1
            else:
                out.append(m)
        if self.mav.buf_len() > 0:
            st.truncated += 1
        self._reset()
        st.messages += len(out)
        return out
