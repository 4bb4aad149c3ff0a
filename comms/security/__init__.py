"""comms.security: field mode (mutual TLS + CN-keyed Zenoh access control) and MAVLink 2 signing.

Light to import: ``cryptography`` is loaded only by the key generator functions, zenoh not at all.
See docs/SECURITY.md.
"""

from __future__ import annotations

from .errors import FieldProfileError, KeyMaterialError, SecurityError
from .field import FieldSecurity, access_control_dict, check_field_profile, field_config, tls_dict
from .keygen import KeyLayout, init_keys, load_signing_key, node_names, parse_sysids
from .mavsign import (Reason, SignatureVerifier, TimestampStore, Verdict, VerifierConfig, frame_is_signed,
                      mavlink_timestamp, message_is_signed, setup_signing, sign_frame)
from .cli import add_field_args, field_zenoh_config
from .link import LinkSigning, gate_mavutil

__all__ = ["FieldProfileError", "FieldSecurity", "KeyLayout", "LinkSigning", "KeyMaterialError", "Reason", "SecurityError",
           "SignatureVerifier", "TimestampStore", "Verdict", "VerifierConfig", "access_control_dict",
           "add_field_args", "check_field_profile", "field_config", "field_zenoh_config", "frame_is_signed", "gate_mavutil",
           "init_keys", "load_signing_key", "mavlink_timestamp", "message_is_signed", "node_names", "parse_sysids", "setup_signing",
           "sign_frame", "tls_dict"]
