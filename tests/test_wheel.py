"""A wheel is a complete install: built from this tree and installed into a fresh venv.

The wheel must carry the firmware's C sources (``magman/_firmware``), the
shipped scenarios and the live view's page, so that from ``pip install`` alone
(no source checkout anywhere near) the demo runs, ``[controller] backend = "c"``
builds and runs the C step (and ``"pil"`` the emulated microcontroller, where
arm-none-eabi-gcc and qemu-system-arm exist), and the view serves its page.

The fresh venv gets the wheel with ``pip install --no-deps``; the running
environment's dependencies (numpy, numba, ...) are made visible by a ``.pth``
file written *after* the install, which lists the running site-packages after
the venv's own.  Paths listed in a .pth are not site directories, so their own
.pth files (an editable install's finder) are not processed: ``import magman``
can only find the wheel's copy, which the tests assert.  Every command runs in a
temporary directory, with PYTHONPATH removed and the per-user cache redirected
into it.
"""

from __future__ import annotations

import http.client
import json
import os
import queue
import re
import shutil
import subprocess
import sys
import sysconfig
import threading
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
PACKAGE = REPO / "src" / "magman"

try:
    import hatchling  # noqa: F401 - the build backend, for --no-build-isolation
except ImportError:  # pragma: no cover - the dev extra has it
    pytest.skip("hatchling (the build backend, in the dev extra) is not installed",
                allow_module_level=True)

# The SIL check of tests/test_firmware.py (test_c_backend_simulation_is_safe_and_oscillates):
# the same scenario, duration, metrics and relative agreement.
SIL_DURATION_S = 8.0
SIL_METRICS = ("flat_speed_m_s", "y_rms_m", "estimate_rms_m")
SIL_REL = 0.05


def _source_files(root: Path) -> list[str]:
    """Files under root, relative, without build outputs (what the wheel must carry)."""
    return sorted(f.relative_to(root).as_posix() for f in root.rglob("*")
                  if f.is_file() and "build" not in f.relative_to(root).parts
                  and "__pycache__" not in f.parts)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(dist), str(REPO)],
                          capture_output=True, text=True, cwd=dist)
    assert proc.returncode == 0, proc.stderr
    (whl,) = dist.glob("magman-*.whl")
    return whl


def test_wheel_lists_the_firmware_sources_and_the_package_data(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    firmware = _source_files(FIRMWARE)
    assert {"src/step.c", "include/magman_fw.h", "Makefile", "target/main_pil.c",
            "tests/runner.c", "vectors/generate.py"} <= set(firmware)
    missing = [f for f in firmware if f"magman/_firmware/{f}" not in names]
    assert not missing, f"firmware files missing from the wheel: {missing}"
    assert not [n for n in names if n.startswith("magman/_firmware/build/")]
    for sub in ("view/static", "scenarios"):
        data = [f"magman/{sub}/{f}" for f in _source_files(PACKAGE / sub)]
        assert data and set(data) <= names, sub


@pytest.fixture(scope="module")
def installed(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A fresh venv with the wheel; its python, magman, environment and a work directory."""
    root = tmp_path_factory.mktemp("fresh")
    env_dir = root / "venv"
    venv.create(env_dir, with_pip=False, symlinks=True)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "MAGMAN_FIRMWARE_BUILD")}
    env["XDG_CACHE_HOME"] = str(root / "cache")
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                           "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, env=env, cwd=root)
    assert proc.returncode == 0, proc.stderr
    site = Path(subprocess.check_output(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        text=True, env=env, cwd=root).strip())
    # After the install: pip must not see (and offer to replace) the running env's magman.
    host = dict.fromkeys([sysconfig.get_path("purelib"), sysconfig.get_path("platlib")])
    (site / "zz_running_env.pth").write_text("\n".join(host) + "\n")
    work = root / "work"
    work.mkdir()
    return {"root": root, "env_dir": env_dir, "py": py, "magman": env_dir / "bin" / "magman",
            "site": site, "env": env, "work": work}


def _run(inst: dict, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([str(inst["magman"]), *args], capture_output=True, text=True,
                          env=inst["env"], cwd=inst["work"], timeout=timeout)


def _info(inst: dict) -> dict:
    code = ("import json, magman, magman.firmware as f; print(json.dumps({'file': "
            "magman.__file__, 'fw': str(f.FIRMWARE_DIR), 'packaged': f.PACKAGED, "
            "'build': str(f.build_dir())}))")
    out = subprocess.check_output([str(inst["py"]), "-c", code], text=True, env=inst["env"],
                                  cwd=inst["work"])
    return json.loads(out)


def _scenario(inst: dict, name: str, backend: str | None) -> Path:
    """The installed natural_oscillation.toml, with ``[controller] backend`` set."""
    text = (inst["site"] / "magman" / "scenarios" / "natural_oscillation.toml").read_text()
    if backend is not None:
        assert "\n[controller]\n" in text
        text = text.replace("\n[controller]\n", f'\n[controller]\nbackend = "{backend}"\n')
    path = inst["work"] / f"{name}.toml"
    path.write_text(text)
    return path


def _metrics(inst: dict, backend: str | None) -> dict:
    name = f"no_{backend or 'python'}"
    r = _run(inst, "simulate", str(_scenario(inst, name, backend)), "--duration",
             str(SIL_DURATION_S), "--no-plots", "--json", "--out", str(inst["work"] / name))
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def test_installed_package_is_the_wheel_with_its_firmware(installed: dict) -> None:
    info = _info(installed)
    venv_dir = installed["env_dir"].resolve()
    assert Path(info["file"]).resolve().is_relative_to(venv_dir), info
    assert info["packaged"] and Path(info["fw"]).is_relative_to(venv_dir), info
    assert (Path(info["fw"]) / "src" / "step.c").is_file()
    # builds go to the per-user cache, keyed by the sources, never into site-packages
    assert Path(info["build"]).parent == (installed["root"] / "cache" / "magman" / "firmware")


def test_demo_runs_from_the_wheel(installed: dict) -> None:
    out = installed["work"] / "demo"
    r = _run(installed, "demo", "--duration", "1", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    rec = json.loads(r.stdout)
    assert rec["scenario"] == "natural_oscillation" and rec["event"] is None
    assert (out / "metrics.json").is_file()


def test_c_backend_runs_from_the_wheel_and_agrees_with_python(installed: dict) -> None:
    c, py = _metrics(installed, "c"), _metrics(installed, None)
    for key in SIL_METRICS:
        assert abs(c[key] - py[key]) <= SIL_REL * abs(py[key]), (key, c[key], py[key])
    build = Path(_info(installed)["build"])
    assert (build / "host" / "libmagman_fw.so").is_file()
    assert not (installed["site"] / "magman" / "_firmware" / "build").exists()


def test_fmu_is_built_from_the_wheel(installed: dict) -> None:
    # magman fmu compiles the packaged sources (magman/_firmware/fmu, src) in a
    # temporary folder: nothing is written into site-packages
    pytest.importorskip("fmpy", reason="FMPy (extra fmu) gives the FMI headers")
    out = installed["work"] / "plant.fmu"
    r = _run(installed, "fmu", "natural_oscillation", "--part", "plant", "--out", str(out),
             "--no-win64", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
    assert {"binaries/linux64/magman_plant.so", "sources/plant_fmu.c"} <= names
    assert not (installed["site"] / "magman" / "_firmware" / "build").exists()


@pytest.mark.slow
@pytest.mark.skipif(not all(map(shutil.which, ("arm-none-eabi-gcc", "qemu-system-arm", "make"))),
                    reason="arm-none-eabi-gcc, qemu-system-arm or make not installed")
def test_pil_backend_runs_from_the_wheel_and_agrees_with_python(installed: dict) -> None:
    pil, py = _metrics(installed, "pil"), _metrics(installed, None)
    # Not estimate_rms_m: a STEP reply later than the serial timeout (the emulator runs free
    # on a shared host) is a tick of all coils off with no estimate, so that RMS is NaN.
    for key in ("flat_speed_m_s", "y_rms_m"):
        assert abs(pil[key] - py[key]) <= SIL_REL * abs(py[key]), (key, pil[key], py[key])
    assert (Path(_info(installed)["build"]) / "pil.elf").is_file()
    assert not (installed["site"] / "magman" / "_firmware" / "build").exists()


def _get(port: int, path: str) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", path)
    r = conn.getresponse()
    return r.status, r.read()


def test_live_view_page_is_served_from_the_wheel(installed: dict) -> None:
    proc = subprocess.Popen(
        [str(installed["magman"]), "demo", "--view", "0", "--duration", "600", "--no-plots",
         "--json", "--out", str(installed["work"] / "view")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=installed["env"],
        cwd=installed["work"])
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True).start()
    try:
        port = None
        while port is None:
            line = lines.get(timeout=600)  # the first run may compile the kernels
            m = re.search(r"live view on http://127\.0\.0\.1:(\d+)/", line)
            port = int(m.group(1)) if m else None
        status, page = _get(port, "/")
        assert status == 200 and page == (PACKAGE / "view" / "static" / "index.html").read_bytes()
        assets = re.findall(rb'(?:href|src)="([\w.-]+\.(?:css|js))"', page)
        assert {b"view.css", b"view.js"} <= set(assets)
        for a in assets:
            status, body = _get(port, "/" + a.decode())
            assert status == 200 and body == (PACKAGE / "view" / "static" / a.decode()).read_bytes()
        # the page's own stop control ends the run normally
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("POST", "/control", body=json.dumps({"action": "stop"}),
                     headers={"Content-Type": "application/json"})
        assert conn.getresponse().status == 200
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0
        assert json.loads(out)["event"] == "stopped"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
