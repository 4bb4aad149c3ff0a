"""Entry point: ``python -m groundstation``."""
import sys

from .cli import main

sys.exit(main())
