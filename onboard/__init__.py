"""onboard: the per-drone agent. ``onboard.core`` is the pure D²OC engine shared by both harnesses."""
