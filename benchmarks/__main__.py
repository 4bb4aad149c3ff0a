"""Dispatcher: ``python -m benchmarks NAME [args...]`` runs ``benchmarks/NAME.py``'s ``main(argv)``.

Any module dropped into this folder with a ``main(argv: list[str]) -> int | None`` function is
picked up without editing this file; ``python -m benchmarks`` lists them.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path


def available() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(m.name for m in pkgutil.iter_modules([str(here)])
                  if not m.name.startswith("_") and not m.ispkg)


def _summary(name: str) -> str:
    path = Path(__file__).resolve().parent / f"{name}.py"
    try:
        for line in path.read_text(encoding="utf-8").splitlines():
            line = line.strip().strip('"').strip("'").strip()
            if line and not line.startswith("#") and not line.startswith("from __future__"):
                return line
    except OSError:
        pass
    return ""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    names = available()
    if not argv or argv[0] in ("-h", "--help", "list"):
        print("usage: python -m benchmarks NAME [options]   (python -m benchmarks NAME --help)")
        print("benchmarks:")
        for n in names:
            print(f"  {n:12s} {_summary(n)}")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in names:
        print(f"python -m benchmarks: error: unknown benchmark {name!r}; available: {', '.join(names) or 'none'}",
              file=sys.stderr)
        return 2
    module = importlib.import_module(f"benchmarks.{name}")
    entry = getattr(module, "main", None)
    if not callable(entry):
        print(f"python -m benchmarks: error: benchmarks/{name}.py has no main(argv)", file=sys.stderr)
        return 2
    rc = entry(rest)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
