"""Speed and scale benchmarks (not timed tests). Run ``python -m benchmarks NAME [options]``."""
