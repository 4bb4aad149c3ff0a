"""comms: the wire of the swarm stack (schemas, keys, transports, gates, Zenoh sessions, presence).

Importing this package is light: numpy only, no zenoh, no socket. The Zenoh-backed names
(ZenohConfig, ZenohTransport, open_seed, ...) import comms.session, and zenoh, on first use.
"""

from __future__ import annotations

from .errors import (CommsError, ConfigError, DecodeError, DropReason, EncodeError, KeyExprError,
                     TransportError)
from .gate import Clock, LatencyTransport, LossyTransport, ManualClock, MonotonicClock, RangeGate
from .inbox import DropCounter, Inbox, SequenceTracker
from .keys import Keys, ParsedKey, key_matches
from .schema import (HEADER_SIZE, SCHEMA_VERSION, AgentStatusMsg, CommandCode, DecodeLimits,
                     FlightState, Header, Message, MsgType, OperatorCommandMsg, SampleSetMsg, decode,
                     decode_command, decode_sample_set, decode_status, encode, encode_command,
                     encode_sample_set, encode_status, peek_header)
from .presence import Presence, PresenceEvent, PresenceMonitor, PresenceTable, declare_presence
from .transport import MemoryBus, MemoryTransport, Subscription, Transport

_LAZY = {
    "ZenohConfig": "session", "ZenohTransport": "session", "open_seed": "session",
    "open_session": "session", "SeedSession": "session", "DEFAULT_SEED_ENDPOINT": "session",
}

__all__ = [
    "AgentStatusMsg", "Clock", "CommandCode", "CommsError", "ConfigError", "DecodeError",
    "DecodeLimits", "DropCounter", "DropReason", "EncodeError", "FlightState", "HEADER_SIZE",
    "Header", "Inbox", "KeyExprError", "Keys", "LatencyTransport", "LossyTransport", "ManualClock",
    "MemoryBus", "MemoryTransport", "Message", "MonotonicClock", "MsgType", "OperatorCommandMsg",
    "ParsedKey", "Presence", "PresenceEvent", "PresenceMonitor", "PresenceTable", "RangeGate",
    "SCHEMA_VERSION", "SampleSetMsg", "SequenceTracker", "Subscription", "Transport",
    "TransportError", "declare_presence", "decode", "decode_command", "decode_sample_set",
    "decode_status", "encode", "encode_command", "encode_sample_set", "encode_status",
    "key_matches", "peek_header",
    *_LAZY,
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module 'comms' has no attribute {name!r}")
