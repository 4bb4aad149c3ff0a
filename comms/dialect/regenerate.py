"""Regenerate the committed Python module of our MAVLink dialect from d2oc.xml.

Run ``python -m comms.dialect.regenerate`` after editing ``d2oc.xml``; the test
``tests/sim_vehicle/test_dialect.py`` fails when the committed module is stale.
mavgen resolves ``<include>common.xml</include>`` next to the XML, so the XML is copied
into a temporary folder together with pymavlink's own common/standard/minimal XMLs.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
XML_PATH = HERE / "d2oc.xml"
MODULE_PATH = HERE / "d2oc_mavlink.py"
_INCLUDES = ("common.xml", "standard.xml", "minimal.xml")


def generate_source() -> str:
    """Run pymavlink's mavgen (Python 3, wire protocol 2.0) on d2oc.xml; return the module text."""
    # local imports: the code generator is needed only when regenerating, not to check the module
    from pymavlink.generator import mavgen
    import pymavlink.dialects.v20 as v20

    src_dir = pathlib.Path(v20.__file__).resolve().parent
    with tempfile.TemporaryDirectory(prefix="d2oc_mavgen_") as tmp:
        tmp_dir = pathlib.Path(tmp)
        for name in _INCLUDES:
            shutil.copy(src_dir / name, tmp_dir / name)
        xml = tmp_dir / "d2oc.xml"
        shutil.copy(XML_PATH, xml)
        out = tmp_dir / "d2oc_mavlink.py"
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=False)
        if not mavgen.mavgen(opts, [str(xml)]):
            raise RuntimeError(f"mavgen failed on {XML_PATH}")
        return _normalize(out.read_text())


def _normalize(text: str) -> str:
    """Drop the lines mavgen fills with machine-specific paths, so the output is reproducible."""
    return "".join(line for line in text.splitlines(keepends=True) if "d2oc_mavgen_" not in line)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the committed module is stale")
    args = parser.parse_args(argv)
    text = generate_source()
    if args.check:
        same = MODULE_PATH.exists() and MODULE_PATH.read_text() == text
        print("up to date" if same else f"stale: {MODULE_PATH}")
        return 0 if same else 1
    MODULE_PATH.write_text(text)
    print(f"wrote {MODULE_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
