"""Generate `protocols/mavlink_geol1.py` from `protocols/geol1.xml` with pymavlink's mavgen.

The generated module is checked in (no build step at install time) with `mavlink_geol1.json`
(the pymavlink version that generated it and the XML's SHA-256); `tests/protocols/
test_protocols_dialect.py` regenerates it and compares byte for byte under that pymavlink version
(under another one, message for message: ids, CRC extras, fields), so an edit to the XML without
regenerating fails CI. Run `python -m geol1.protocols.generate` after editing the XML.

common.xml (and the standard.xml / minimal.xml it includes) are taken from the installed
pymavlink, so the dialect always matches the library that parses it.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

HERE = Path(__file__).parent
XML = HERE / "geol1.xml"
OUT = HERE / "mavlink_geol1.py"
STAMP = HERE / "mavlink_geol1.json"


def pymavlink_version() -> str:
    from importlib.metadata import version

    return version("pymavlink")


def xml_sha256() -> str:
    import hashlib

    return hashlib.sha256(XML.read_bytes()).hexdigest()


def pymavlink_xml_dir() -> Path:
    import pymavlink.dialects.v20 as v20

    return Path(v20.__file__).parent


def generate_text() -> str:
    """Run mavgen (Python 3, MAVLink 2.0, XML validated) and return the module source."""
    import contextlib
    import io

    from pymavlink.generator import mavgen

    with tempfile.TemporaryDirectory() as d, contextlib.redirect_stdout(io.StringIO()):
        tmp = Path(d)
        for name in ("minimal.xml", "standard.xml", "common.xml"):
            shutil.copy(pymavlink_xml_dir() / name, tmp / name)
        shutil.copy(XML, tmp / "geol1.xml")
        out = tmp / "mavlink_geol1"
        opts = SimpleNamespace(
            output=str(out),
            wire_protocol="2.0",
            language="Python3",
            validate=True,
            error_limit=200,
            strict_units=False,
            exit_code=False,
        )
        ok = mavgen.mavgen(opts, [str(tmp / "geol1.xml")])
        if ok is False:
            raise RuntimeError("mavgen failed on geol1.xml")
        text = (tmp / "mavlink_geol1.py").read_text()
    return text


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    argparse.ArgumentParser(
        prog="python -m geol1.protocols.generate",
        description=f"Regenerate {OUT.name} and {STAMP.name} from {XML.name} with the installed pymavlink "
                    "(overwrites both; a test compares them with the XML)").parse_args(argv)
    text = generate_text()
    OUT.write_text(text)
    STAMP.write_text(json.dumps({"pymavlink": pymavlink_version(), "xml_sha256": xml_sha256()}, indent=2) + "\n")
    print(f"wrote {OUT} ({len(text)} bytes) and {STAMP.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
