"""Build the hand-written C FMUs of ``tests/resources/fmi_*`` with gcc (test helpers, not tests).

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
TYPED = os.path.join(os.path.dirname(__file__), "resources", "fmi_typed")


def build_fmu(name: str, out_dir, *, defines: tuple[str, ...] = (), fmu_name: str | None = None,
              resources: str = RESOURCES, xml_edit=None, stubs: bool = True) -> str:
    """Compile ``<name>.c`` with ``<name>.xml`` into ``out_dir/<fmu_name or name>.fmu``.

    The FMI version is read from the XML: FMI 2 goes to ``binaries/linux64``, FMI 3 to
    ``binaries/x86_64-linux`` and is linked with ``<name>_stubs.c`` when the fixture has one,
    else with meshflight's ``fmus/c/fmi3_stubs.c`` (unless ``stubs=False``).  ``xml_edit(text) -> text``
    changes the model description (a variant of the same binary).
    """
    RESOURCES = resources  # noqa: N806 - the folder of this fixture
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the C test FMUs cannot be built")
    import fmpy
    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    xml = os.path.join(RESOURCES, f"{name}.xml")
    with open(xml) as fh:
        xml_text = fh.read()
    fmi3 = 'fmiVersion="3.0"' in xml_text
    if xml_edit is not None:
        xml_text = xml_edit(xml_text)
    out_dir = str(out_dir)
    so = os.path.join(out_dir, f"{fmu_name or name}_{name}.so")
    sources = [os.path.join(RESOURCES, f"{name}.c")]
    own_stubs = os.path.join(RESOURCES, f"{name}_stubs.c")
    if os.path.isfile(own_stubs):
        sources.append(own_stubs)
    elif fmi3 and stubs:
        sources.append(os.path.join(os.path.dirname(__file__), "..", "fmus", "c", "fmi3_stubs.c"))
    cmd = [gcc, "-shared", "-fPIC", "-O1", "-I", headers, "-I", RESOURCES, *[f"-D{d}" for d in defines],
           *sources, "-o", so, "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    path = os.path.join(out_dir, f"{fmu_name or name}.fmu")
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", xml_text)
        zf.write(so, f"binaries/{'x86_64-linux' if fmi3 else 'linux64'}/{name}.so")
        zf.write(os.path.join(RESOURCES, f"{name}.c"), f"sources/{name}.c")
    return path
