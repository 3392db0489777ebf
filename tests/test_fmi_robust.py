"""FMU robustness (issue 18, FMU part): hostile archives and XML refused inside meshflight.fmus, temp
folders of killed runs removed, and an FMU looping forever in doStep interrupted by Ctrl-C or fmu_timeout.

The looping FMU is tests/resources/fmi_typed/typed2.c compiled with -DLOOP_FOREVER (it touches the
file named by MF_LOOP_MARK, then spins).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import zipfile

import pytest

pytest.importorskip("fmpy")

from fmi_fixtures import TYPED, build_fmu  # noqa: E402
from meshflight.components.errors import FMUError  # noqa: E402
from meshflight.fmus import archive  # noqa: E402
from meshflight.fmus.block import FmuBlock  # noqa: E402
from meshflight.fmus.stepping import FmuInstance  # noqa: E402

PY = sys.executable
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return build_fmu("typed2", tmp_path_factory.mktemp("good"), resources=TYPED)


@pytest.fixture(scope="module")
def looping(tmp_path_factory):
    return build_fmu("typed2", tmp_path_factory.mktemp("loop"), resources=TYPED, defines=("LOOP_FOREVER",),
                     fmu_name="loop")


def _copy_with(src, dst, extra=(), replace=None):
    """The FMU ``src`` rewritten to ``dst`` with extra members (name, bytes, ZipInfo attrs) or one replaced."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for zi in zin.infolist():
            data = zin.read(zi)
            if replace and zi.filename == replace[0]:
                data = replace[1]
            zout.writestr(zi.filename, data)
        for name, data, attr in extra:
            zi = zipfile.ZipInfo(name)
            zi.external_attr = attr
            zi.compress_type = zipfile.ZIP_DEFLATED
            zout.writestr(zi, data)
    return str(dst)


@pytest.mark.parametrize("entry, attr, message", [
    ("/abs.txt", 0, "unsafe entry '/abs.txt'"),
    ("resources/../../up.txt", 0, "unsafe entry 'resources/../../up.txt'"),
    ("resources\\win.txt", 0, "unsafe entry 'resources\\\\win.txt'"),
    ("C:/drive.txt", 0, "unsafe entry 'C:/drive.txt'"),
    ("resources/link", (0o120777 << 16), "entry 'resources/link' is a symbolic link"),
])
def test_unsafe_entries_are_refused_before_extraction(good, tmp_path, entry, attr, message):
    bad = _copy_with(good, tmp_path / "bad.fmu", extra=[(entry, b"/etc/passwd", attr)])
    with pytest.raises(FMUError, match="cannot load the FMU 'bad.fmu'") as e:
        FmuBlock("v", path=bad)
    assert message in str(e.value)
    with pytest.raises(FMUError, match="unsafe|symbolic"):
        archive.extract(bad)                  # the extractor itself refuses too


def test_zip_bomb_is_refused(good, tmp_path):
    # 64 MB of zeros deflate to ~64 kB: a ratio of ~1000, above the limit of 200 (archive.MAX_RATIO)
    bad = _copy_with(good, tmp_path / "bomb.fmu", extra=[("resources/zeros.bin", bytes(64 * 1024 ** 2), 0)])
    with pytest.raises(FMUError, match="entry 'resources/zeros.bin' expands .* times .*zip bomb"):
        FmuBlock("v", path=bad)


def test_entities_and_dtd_in_the_model_description_are_refused(good, tmp_path):
    with zipfile.ZipFile(good) as zf:
        md = zf.read("modelDescription.xml").decode()
    xxe = md.replace('<?xml version="1.0" encoding="UTF-8"?>',
                     '<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]>')
    bad = _copy_with(good, tmp_path / "xxe.fmu", replace=("modelDescription.xml", xxe.encode()))
    with pytest.raises(FMUError, match=r"modelDescription.xml: line 2: a DTD or entity declaration \(<!DOCTYPE\)"):
        FmuBlock("v", path=bad)


def test_malformed_and_huge_model_descriptions(good, tmp_path, monkeypatch):
    with zipfile.ZipFile(good) as zf:
        md = zf.read("modelDescription.xml").decode()
    broken = md.replace("</ModelVariables>", "</ModelVariable>")
    bad = _copy_with(good, tmp_path / "broken.fmu", replace=("modelDescription.xml", broken.encode()))
    line = broken[:broken.index("</ModelVariable>")].count("\n") + 1
    with pytest.raises(FMUError, match=f"modelDescription.xml: line {line}: malformed XML"):
        FmuBlock("v", path=bad)
    monkeypatch.setattr(archive, "MAX_XML_BYTES", 1000)      # the real limit is 64 MB; the check is the same
    with pytest.raises(FMUError, match=r"modelDescription.xml is [\d,]+ bytes \(limit 1,000\)"):
        FmuBlock("v", path=good)


def test_temp_folder_of_a_killed_run_is_removed_by_the_next(good, tmp_path):
    # a child unpacks the FMU (into meshflight-fmu-<pid>-*) and is killed with SIGKILL, so its atexit
    # cleanup never runs; the next process to unpack an FMU removes the folder of the dead pid
    env = dict(os.environ, TMPDIR=str(tmp_path))
    child = subprocess.Popen([PY, "-c", textwrap.dedent(f"""
        import time
        from meshflight.fmus import archive
        print(archive.unpacked({good!r}), flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    folder = child.stdout.readline().strip()
    assert os.path.basename(folder).startswith(f"meshflight-fmu-{child.pid}-") and os.path.isdir(folder)
    child.send_signal(signal.SIGKILL)
    child.wait(10)
    assert os.path.isdir(folder)                                   # left behind by the killed run
    live = tmp_path / f"meshflight-fmu-{os.getpid()}-keep"         # a live process's folder is kept
    live.mkdir()
    out = subprocess.run([PY, "-c", f"from meshflight.fmus import archive; print(archive.unpacked({good!r}))"],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert not os.path.exists(folder) and live.is_dir()
    assert not os.path.exists(out.stdout.strip())                  # and the new one removed at its exit


def test_fmu_timeout_abandons_a_dostep_that_never_returns(looping):
    b = FmuBlock("spin", path=looping, fmu_timeout=0.3)
    inst = FmuInstance(b)
    t0 = time.monotonic()
    with pytest.raises(FMUError, match=r"block 'spin': fmi2DoStep did not return within 0.3 s \(fmu_timeout\) "
                                       r"at t = 0 s; the call was abandoned"):
        inst.do_step(0.0, 0.01)
    assert time.monotonic() - t0 < 5
    inst.free()                                 # a stuck instance is left alone, not freed under the worker
    assert inst.stuck


@pytest.mark.parametrize("signum, rc, line", [(signal.SIGINT, 130, "meshflight: interrupted"),
                                             (signal.SIGTERM, 143, "meshflight: terminated by SIGTERM")])
def test_ctrl_c_interrupts_an_fmu_looping_in_dostep(looping, tmp_path, signum, rc, line):
    topo = tmp_path / "spin.toml"
    topo.write_text(textwrap.dedent(f"""
        sample_time = 0.01
        t_final = 1.0
        [[blocks]]
        name = "u"
        type = "Constant"
        params = {{ value = 1.0 }}
        [[blocks]]
        name = "spin"
        type = "FMU"
        params = {{ path = "{looping}" }}
        [[connections]]
        from = "u.y"
        to = "spin.u"
    """))
    mark = tmp_path / "inside"
    env = dict(os.environ, MF_LOOP_MARK=str(mark), TMPDIR=str(tmp_path))
    proc = subprocess.Popen([PY, "-c", "import sys; from meshflight.cli import main; sys.exit(main())", "run", str(topo), "--log", str(tmp_path / "run.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while not mark.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the FMU never entered doStep"
            time.sleep(0.05)
        time.sleep(0.3)                          # well inside the loop
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=20)  # without the worker thread this would wait forever
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == rc, err
    assert err.strip().splitlines()[-1] == line   # progress lines may precede it
    assert not [f for f in os.listdir(tmp_path) if f.startswith("meshflight-fmu-")]   # unpacked FMU removed
