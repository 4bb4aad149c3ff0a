"""Errors raised by the comms package.

Every class subclasses a built-in category so callers can catch either ours or the built-in
one. Third-party (zenoh) errors are translated at the boundary into these.
"""

from __future__ import annotations

from enum import Enum

__all__ = [
    "CommsError",
    "ConfigError",
    "DecodeError",
    "DropReason",
    "EncodeError",
    "KeyExprError",
    "TransportError",
]


class DropReason(str, Enum):
    """Why an inbound payload was dropped (the label used by DropCounter and the listen tool)."""

    TOO_LARGE = "too_large"              # payload longer than DecodeLimits.max_payload_bytes
    TRUNCATED = "truncated"              # shorter than the header or than the header says
    BAD_MAGIC = "bad_magic"              # first two bytes are not b"D2"
    BAD_VERSION = "bad_version"          # unknown schema version
    BAD_TYPE = "bad_type"                # unknown message type, or not the type expected
    BAD_LENGTH = "bad_length"            # body length / array lengths inconsistent
    BAD_SENDER = "bad_sender"            # sender sysid out of range, or key and header disagree
    NOT_FINITE = "not_finite"            # NaN or inf where a finite number is required
    NEGATIVE = "negative"                # negative weight, variance, std or ledger entry
    WEIGHTS_SUM = "weights_sum"          # map weights do not sum to 1 within tolerance
    OUT_OF_DOMAIN = "out_of_domain"      # a position outside the receiver's extent + margin
    TOO_MANY_SAMPLES = "too_many_samples"  # more samples than DecodeLimits.max_samples
    TOO_MANY_AGENTS = "too_many_agents"  # more ledger slots than DecodeLimits.max_agents
    BAD_FIELD = "bad_field"              # enum code, string or other field out of its domain
    STALE_SEQ = "stale_seq"              # sequence number not newer than the last accepted one
    OUT_OF_RANGE = "out_of_range"        # range gate: sender farther than r_c (not malformed)


class CommsError(Exception):
    """Base class of every comms error."""


class DecodeError(CommsError, ValueError):
    """A payload failed validation. ``reason`` says which rule failed (a DropReason)."""

    def __init__(self, reason: DropReason, message: str) -> None:
        super().__init__(f"{reason.value}: {message}")
        self.reason = reason


class EncodeError(CommsError, ValueError):
    """A message cannot be encoded (wrong shapes, non-finite values, out-of-range fields)."""


class ConfigError(CommsError, ValueError):
    """A comms configuration value is invalid (unknown key, bad endpoint, bad mode)."""


class KeyExprError(CommsError, ValueError):
    """A key expression or swarm name is malformed."""


class TransportError(CommsError, ConnectionError):
    """The transport failed (session could not open, was closed, or zenoh raised)."""
