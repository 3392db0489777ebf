"""Build the hand-written C FMUs of ``tests/resources/fmi_events`` with gcc (test helpers, not tests).

The FMI 2 headers are the ones fmpy ships (``fmpy/c-code``); a test using
these skips cleanly when gcc is missing.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import zipfile

import pytest

RESOURCES = os.path.join(os.path.dirname(__file__), "resources", "fmi_events")


def build_fmu(name: str, out_dir, *, defines: tuple[str, ...] = (), fmu_name: str | None = None) -> str:
    """Compile ``<name>.c`` with ``<name>.xml`` into ``out_dir/<fmu_name or name>.fmu`` (FMI 2, linux64)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the C test FMUs cannot be built")
    import fmpy
    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    out_dir = str(out_dir)
    so = os.path.join(out_dir, f"{fmu_name or name}_{name}.so")
    cmd = [gcc, "-shared", "-fPIC", "-O1", "-I", headers, *[f"-D{d}" for d in defines],
           os.path.join(RESOURCES, f"{name}.c"), "-o", so]
    subprocess.run(cmd, check=True, capture_output=True)
    path = os.path.join(out_dir, f"{fmu_name or name}.fmu")
    with zipfile.ZipFile(path, "w") as zf:
        zf.write(os.path.join(RESOURCES, f"{name}.xml"), "modelDescription.xml")
        zf.write(so, f"binaries/linux64/{name}.so")
        zf.write(os.path.join(RESOURCES, f"{name}.c"), f"sources/{name}.c")
    return path
