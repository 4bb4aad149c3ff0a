"""onboard: the per-drone agent. ``onboard.core`` is the pure D²OC engine shared by both harnesses.

The agent process is ``python -m onboard`` (docs/ONBOARD.md). Import the parts from their modules
(``onboard.agent``, ``onboard.mission``, ``onboard.link``, ...): this package imports nothing, so
``import onboard.core`` (the in-process harness) pulls in neither pymavlink nor zenoh nor torch.
"""
