"""pymavlink Python dialect generated from rosflight_dnac.xml (+ upstream's
rosflight.xml), the same XML build.sh generates the firmware's C headers from.

    mav = load_dialect()            # the generated module
    link = mav.MAVLink(None, srcSystem=255, srcComponent=0)

The module is generated with ``python3 -m pymavlink.tools.mavgen --lang=Python
--wire-protocol=1.0`` into ``<out_dir>`` (default: the build dir, keyed by the
hash of both XMLs) and loaded by path, so nothing generated is committed.
"""
from __future__ import annotations

import hashlib
import importlib.util
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from . import locate


def upstream_xml(rosflight_src: Path | None = None) -> Path:
    """Upstream's rosflight.xml: from the build copy, $ROSFLIGHT_SRC or ../shared."""
    import os

    candidates = []
    if rosflight_src is not None:
        candidates.append(Path(rosflight_src))
    if locate.firmware_source() is not None:
        candidates.append(locate.firmware_source())
    if os.environ.get("ROSFLIGHT_SRC"):
        candidates.append(Path(os.environ["ROSFLIGHT_SRC"]))
    candidates.append(locate.PROJECT_ROOT.parent / "shared" / "rosflight_firmware")
    for c in candidates:
        xml = c / "comms" / "mavlink" / "rosflight.xml"
        if xml.is_file():
            return xml
    raise FileNotFoundError("rosflight.xml not found: set ROSFLIGHT_SRC or run sim_link/rosflight/build.sh")


def generate(out_dir: Path | None = None, rosflight_src: Path | None = None) -> Path:
    """Generates the Python dialect module; returns the .py path (cached by XML hash)."""
    up = upstream_xml(rosflight_src)
    digest = hashlib.sha256(locate.DIALECT_XML.read_bytes() + up.read_bytes()).hexdigest()[:16]
    out_dir = Path(out_dir) if out_dir is not None else locate.build_root() / f"pydialect-{digest}"
    target = out_dir / "rosflight_dnac.py"
    if target.is_file():
        return target
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        shutil.copy(locate.DIALECT_XML, Path(tmp) / "rosflight_dnac.xml")
        shutil.copy(up, Path(tmp) / "rosflight.xml")
        gen = Path(tmp) / "rosflight_dnac.py"
        subprocess.run(
            [sys.executable, "-m", "pymavlink.tools.mavgen", "--lang=Python", "--wire-protocol=1.0",
             f"--output={gen}", str(Path(tmp) / "rosflight_dnac.xml")],
            check=True, capture_output=True, text=True)
        gen.replace(target)  # atomic: concurrent callers see a whole file
    return target


def load_dialect(out_dir: Path | None = None, rosflight_src: Path | None = None) -> ModuleType:
    """Generates (if needed) and imports the dialect module by path."""
    path = generate(out_dir, rosflight_src)
    name = f"dnac_rosflight_dialect_{abs(hash(str(path)))}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
