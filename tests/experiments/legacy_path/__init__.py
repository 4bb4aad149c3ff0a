"""A frozen copy of the in-process harness and its policies as they were before issue 13 (the
per-agent wiring written three times), kept only to show that the one-Mission path gives the same
results for the same seed. Deleted once that is shown."""
