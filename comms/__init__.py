"""comms: the wire of the swarm stack (schemas, keys, transports, gates, Zenoh sessions, presence).

Importing this package is light: numpy only, no zenoh, no socket (``comms.session`` imports
zenoh only when a session is opened). The MAVLink contract is the subpackages ``comms.dialect``
(the generated dialect) and ``comms.mavlink`` (mode tables, decoder, enum values); field
security and MAVLink signing are ``comms.security``.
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
from .session import (DEFAULT_SEED_ENDPOINT, SeedSession, ZenohConfig, ZenohTransport, open_seed,
                      open_session)
from .transport import MemoryBus, MemoryTransport, Subscription, Transport

__all__ = [
    "AgentStatusMsg", "Clock", "CommandCode", "CommsError", "ConfigError", "DecodeError",
    "DecodeLimits", "DropCounter", "DropReason", "EncodeError", "FlightState", "HEADER_SIZE",
    "Header", "Inbox", "KeyExprError", "Keys", "LatencyTransport", "LossyTransport", "ManualClock",
    "MemoryBus", "MemoryTransport", "Message", "MonotonicClock", "MsgType", "OperatorCommandMsg",
    "ParsedKey", "Presence", "PresenceEvent", "PresenceMonitor", "PresenceTable", "RangeGate",
    "SCHEMA_VERSION", "SampleSetMsg", "SequenceTracker", "Subscription", "Transport",
    "TransportError", "declare_presence", "decode", "decode_command", "decode_sample_set",
    "decode_status", "encode", "encode_command", "encode_sample_set", "encode_status",
    "key_matches", "peek_header", "DEFAULT_SEED_ENDPOINT", "SeedSession", "ZenohConfig",
    "ZenohTransport", "open_seed", "open_session",
]
