"""The FMUs (issue 23) through an importer the project did not write: FMPy.

* FMPy's validation finds no problem in either FMU;
* the two FMUs coupled in a co-simulation loop written here on FMPy's
  ``FMU2Slave`` reproduce ``simulate()`` of the scenario with the C controller
  backend (the same C core; the plant and camera of magman's loop);
* the plant FMU under a plain PID written here, and against the analytic roll
  down a tilted plane; its camera is the camera model, noise included;
* the controller FMU in front of magman's Python plant and camera;
* the builds are deterministic; the command's bad input is one line, exit 2.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from magman.firmware.host import compiler
from magman.scenario import builtin_scenario

fmpy = pytest.importorskip("fmpy", reason="FMPy (pip install 'magman[fmu]') runs the FMUs")
if compiler() is None:  # pragma: no cover - CI has cc
    pytest.skip("no C compiler: the FMUs' binaries need one", allow_module_level=True)

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from magman.fmu import build_fmu  # noqa: E402

DT = 1.0 / 270.0


def scenario(name: str = "natural_oscillation", **changes):  # noqa: ANN201
    return builtin_scenario(name).replace(controller_backend="c", **changes)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """FMUs built once per (scenario, part): linux64 only (win64 has its own test)."""
    cache: dict[tuple, Path] = {}
    root = tmp_path_factory.mktemp("fmu")

    def get(part: str, name: str = "natural_oscillation") -> Path:
        if (part, name) not in cache:
            out = root / f"{name}_{part}.fmu"
            build_fmu(scenario(name), part, out, platforms=("linux64",))
            cache[(part, name)] = out
        return cache[(part, name)]
    return get


class Fmu:
    """An instantiated FMU with its variables by name (FMPy's FMU2Slave)."""

    def __init__(self, path: Path, name: str, tmp: Path, params: dict | None = None) -> None:
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(path), str(tmp)),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for key, value in (params or {}).items():
            self.set(key, value)
        self.fmu.exitInitializationMode()
        self.t = 0.0
        self.k = 0

    def vr(self, names: list[str]) -> list[int]:
        return [self.vars[n].valueReference for n in names]

    def set(self, name: str, value: float | int | bool) -> None:
        t = self.vars[name].type
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean}[t]
        setter(self.vr([name]), [value])

    def real(self, names: list[str]) -> np.ndarray:
        return np.array(self.fmu.getReal(self.vr(names)))

    def step(self) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.k * DT, communicationStepSize=DT)
        self.k += 1

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def names(base: str, n: int) -> list[str]:
    return [f"{base}[{i + 1}]" for i in range(n)]


# -- the importer's checks -----------------------------------------------------------

@pytest.mark.parametrize("part,name", [("plant", "natural_oscillation"),
                                       ("controller", "natural_oscillation"),
                                       ("plant", "three_ball_sync_8x8"),
                                       ("controller", "thesis_observer")])
def test_fmpy_validation_reports_no_problem(built, part, name) -> None:
    assert validate_fmu(str(built(part, name))) == []


def test_every_variable_has_a_description_and_a_unit_where_it_has_one(built) -> None:
    for part in ("plant", "controller"):
        md = read_model_description(str(built(part)))
        defined = {u.name for u in md.unitDefinitions}
        for v in md.modelVariables:
            assert v.description, v.name
            if v.type == "Real":  # FMI 2.0 gives only Reals a unit; "1": dimensionless
                assert v.unit in defined, v.name
        units = {v.name: v.unit for v in md.modelVariables}
        if part == "plant":
            assert units["x[1]"] == "m" and units["tilt_deg"] == "deg"
            assert units["friction_b"] == "kg/s" and units["camera_noise_std_m"] == "m"
            assert units["u[1]"] == "1" and units["camera_rate_hz"] == "Hz"


def test_start_values_read_back_as_the_model_description_writes_them(built, tmp_path) -> None:
    # the C side's tables (fmu_model.h) and the XML come from one table: every
    # parameter's start value, read through the C getters, is the XML's
    for part in ("plant", "controller"):
        f = Fmu(built(part), part, tmp_path / part)
        for v in f.md.modelVariables:
            if v.causality in ("parameter", "input") or v.variability == "constant":
                got = {"Real": f.fmu.getReal, "Integer": f.fmu.getInteger,
                       "Boolean": f.fmu.getBoolean}[v.type]([v.valueReference])[0]
                want = {"Real": float, "Integer": int, "Boolean": lambda s: s in (True, "true")
                        }[v.type](v.start)
                assert got == want, (part, v.name)
        f.close()


def test_fmpy_runs_the_plant_fmu_with_its_own_master(built) -> None:
    # a Simulink or OpenModelica user imports the file and runs it: FMPy's
    # simulate_fmu with the default experiment's step, nothing else given
    res = fmpy.simulate_fmu(str(built("plant")), stop_time=1.0, output=["x[1]", "y[1]"])
    assert res["time"][-1] == pytest.approx(1.0)
    assert np.isfinite(res["x[1]"]).all()


# -- the two FMUs coupled reproduce simulate() --------------------------------------

def couple(plant: Fmu, ctrl: Fmu, n: int, B: int, K: int) -> tuple[np.ndarray, np.ndarray]:
    """The co-simulation master: per tick, camera -> controller -> coils -> both step."""
    meas = names("x_meas", B) + names("y_meas", B)
    valid_p, valid_c = plant.vr(names("valid", B)), ctrl.vr(names("valid", B))
    u_c, u_p = ctrl.vr(names("u", K)), plant.vr(names("u", K))
    meas_p, meas_c = plant.vr(meas), ctrl.vr(meas)
    state = plant.vr(names("x", B) + names("y", B) + names("vx", B) + names("vy", B))
    U, X = np.zeros((n, K)), np.zeros((n, B, 4))
    for k in range(n):
        ctrl.fmu.setReal(meas_c, plant.fmu.getReal(meas_p))
        ctrl.fmu.setBoolean(valid_c, plant.fmu.getBoolean(valid_p))
        u = ctrl.fmu.getReal(u_c)  # direct feedthrough: the command of this tick
        U[k] = u
        X[k] = np.array(plant.fmu.getReal(state)).reshape(4, B).T
        plant.fmu.setReal(u_p, u)
        plant.step()
        ctrl.step()
    return U, X


def fmu_result(ref, X: np.ndarray, U: np.ndarray):  # noqa: ANN001, ANN201
    """A SimulationResult of the FMU run: its own positions (h from the plant's surface)."""
    from magman.dynamics import PlantSpec, make_model

    plant = make_model("simplified", PlantSpec.from_platform(ref.scenario.platform))
    c, v = zip(*(plant.kinematics(x) for x in X), strict=True)
    return dataclasses.replace(ref, positions=np.array(c), velocities=np.array(v),
                               activations=U)


@pytest.mark.parametrize("name", ["natural_oscillation", "thesis_observer",
                                  "reference_tracking"])
def test_coupled_fmus_reproduce_simulate(built, tmp_path, name) -> None:
    from magman.metrics import compute_metrics
    from magman.simulation import simulate

    sc = scenario(name)
    ref = simulate(sc)
    B, K = sc.initial.n_balls, sc.platform.coils.n_coils
    n = ref.activations.shape[0]
    plant = Fmu(built("plant", name), "plant", tmp_path / "p")
    ctrl = Fmu(built("controller", name), "ctrl", tmp_path / "c")
    U, X = couple(plant, ctrl, n, B, K)
    assert np.abs(U - ref.activations).max() <= 1e-5  # issue 23; measured: 0, the same bits
    assert np.abs(X[:, :, :2] - ref.positions[:, :, :2]).max() <= 1e-9
    t_ref = compute_metrics(ref).time_to_steady_s
    t_fmu = compute_metrics(fmu_result(ref, X, U)).time_to_steady_s
    assert t_ref is not None and t_fmu == pytest.approx(t_ref, rel=0.01)
    # and against the float64 Python step of the same scenario: the same time to steady
    # (measured: to 1e-7 s); its activations differ by float32's rounding in the C core,
    # up to 4e-4 (7e-2 in reference tracking's allocation), within the firmware's own
    # derived tolerances (tests/test_firmware.py), so 1e-5 holds only against the C step
    t_py = compute_metrics(simulate(sc.replace(controller_backend="python"))).time_to_steady_s
    assert t_fmu == pytest.approx(t_py, rel=0.01)


# -- the plant FMU alone ------------------------------------------------------------

def test_plant_fmu_rolls_down_a_tilted_plane_as_the_analytic_solution(built, tmp_path) -> None:
    # coils off, no friction, on the flat region: x(t) = x0 + a t^2 / 2 along the fall
    # with a = g sin(tilt) / (7/5) (rolling without slip, Eq. 2.5); RK4 is exact on a
    # quadratic, so the error is rounding
    tilt, az, g = 0.8, 30.0, 9.81
    f = Fmu(built("plant"), "plant", tmp_path, {"tilt_deg": tilt, "tilt_azimuth_deg": az,
                                                "friction_b": 0.0, "gravity_m_s2": g,
                                                "x0[1]": 0.0, "y0[1]": 0.0})
    a = g * np.sin(np.radians(tilt)) / 1.4
    for _ in range(100):
        f.step()
    t = 100 * DT
    x, y = f.real(["x[1]", "y[1]"])
    d = np.array([np.cos(np.radians(az)), np.sin(np.radians(az))])
    assert np.hypot(x, y) < 0.03  # still on the flat region (R = 3 coil diameters)
    np.testing.assert_allclose([x, y], 0.5 * a * t**2 * d, rtol=1e-9, atol=1e-12)
    f.close()


def test_plant_fmu_camera_is_the_camera_model(built, tmp_path) -> None:
    # frame n is taken at tick 6n (45 Hz of 270 Hz) and delivered one camera period
    # later; it is the true position then plus numpy's default_rng(seed).normal noise
    seed, std = 1234, 4e-4
    f = Fmu(built("plant"), "plant", tmp_path, {"seed": seed, "camera_noise_std_m": std})
    noise = np.random.default_rng(seed).normal(0.0, std, size=(40, 1, 2))
    truth, frames = [], []
    for _k in range(6 * 30):
        truth.append(f.real(["x[1]", "y[1]"]))
        valid = f.fmu.getBoolean(f.vr(["valid[1]"]))[0]
        frames.append(f.real(["x_meas[1]", "y_meas[1]"]) if valid else None)
        f.set("u[6]", 0.7)  # a coil on: the ball moves, so a wrong frame would show
        f.step()
    assert all(m is None for m in frames[:6])  # nothing delivered before one period
    for k in range(6, len(frames)):
        n = k // 6 - 1  # the newest frame delivered at tick k
        np.testing.assert_array_equal(frames[k], truth[6 * n] + noise[n, 0])
    f.close()


def test_plant_fmu_under_a_plain_pid(built, tmp_path) -> None:
    # a user's own controller: a PID on the camera's positions written here, its force
    # spread over the four coils around the target by the direction to each coil
    from magman.coilfield import coil_positions

    sc = scenario()

    coils = coil_positions(sc.platform.coils)
    target = coils[5].copy()
    near = np.argsort(np.linalg.norm(coils - target, axis=1))[1:5]
    f = Fmu(built("plant"), "plant", tmp_path, {"x0[1]": target[0] + 0.012,
                                                "y0[1]": target[1] - 0.008})
    kp, ki, kd = 40.0, 10.0, 8.0  # [1/m], [1/(m s)], [s/m]: activation per metre of error
    integral, prev, errs = np.zeros(2), None, []
    for _k in range(270 * 6):
        pos = f.real(["x_meas[1]", "y_meas[1]"])
        if f.fmu.getBoolean(f.vr(["valid[1]"]))[0]:
            e = target - pos
            integral += e * DT
            de = np.zeros(2) if prev is None else (e - prev) / DT
            prev = e
            push = kp * e + ki * integral + kd * de  # where the ball should go
            d = coils[near] - pos
            u = np.clip(d @ push / np.linalg.norm(d, axis=1), 0.0, 1.0)
            for j, c in enumerate(near):
                f.set(f"u[{c + 1}]", float(u[j]))
            errs.append(np.hypot(*(target - f.real(["x[1]", "y[1]"]))))
        f.step()
    first, last = np.mean(errs[:27]), np.mean(errs[-270:])
    # held: within a tenth of the start's 14 mm offset over the last second, i.e. over
    # the target coil and not over a neighbour 30 mm away
    assert last < 0.1 * np.hypot(0.012, 0.008) < first
    f.close()


def test_plant_fmu_reports_the_ball_leaving(built, tmp_path) -> None:
    f = Fmu(built("plant"), "plant", tmp_path, {"tilt_deg": 10.0, "friction_b": 0.0})
    status = None
    for _ in range(270 * 10):
        try:
            f.step()
        except Exception as exc:  # FMPy raises on fmi2Discard
            status = str(exc)
            break
    assert status is not None
    assert f.fmu.getInteger(f.vr(["event"]))[0] == 1  # a ball left the surface


# -- the controller FMU in front of magman's Python plant ----------------------------

class FmuStep:
    """The controller FMU behind ControlStep's interface, for magman's own loop."""

    def __init__(self, ctrl: Fmu, B: int, K: int) -> None:
        from magman.firmware.c_step import FaultCounts, ReferenceFlag

        self.ctrl, self.B, self.K = ctrl, B, K
        self.supervisor = FaultCounts()
        self.controller = ReferenceFlag(False)

    def step(self, t: float, delivered, driver_status=None):  # noqa: ANN001, ANN201
        from magman.measurement import Command

        B = self.B
        if delivered:  # the camera's newest frame, held on the inputs from its delivery
            p = np.asarray(delivered[-1].positions_m, dtype=float).reshape(B, 2)
            seen = np.isfinite(p).all(axis=1)
            self.ctrl.fmu.setReal(self.ctrl.vr(names("x_meas", B) + names("y_meas", B)),
                                  list(np.where(seen, p[:, 0], 0.0)) +
                                  list(np.where(seen, p[:, 1], 0.0)))
            self.ctrl.fmu.setBoolean(self.ctrl.vr(names("valid", B)), [bool(s) for s in seen])
        u = self.ctrl.real(names("u", self.K))
        est = self.ctrl.real(names("x_est", B) + names("y_est", B) + names("vx_est", B)
                             + names("vy_est", B)).reshape(4, B).T
        off = bool(self.ctrl.fmu.getBoolean(self.ctrl.vr(["all_off"]))[0])
        self.ctrl.step()
        zeros = np.zeros((B, 2))
        return Command(t_s=t, activations=u, estimate=est, force_desired=zeros,
                       force_model=zeros, all_off=off, faults=(), reference=None)


def test_controller_fmu_drives_the_python_plant_as_the_c_backend(built, tmp_path,
                                                                  monkeypatch) -> None:
    from magman import objects_loop
    from magman.simulation import simulate

    sc = scenario()
    ref = simulate(sc, engine="objects")
    ctrl = Fmu(built("controller"), "ctrl", tmp_path)
    B, K = sc.initial.n_balls, sc.platform.coils.n_coils
    monkeypatch.setattr(objects_loop, "make_control_step", lambda s: FmuStep(ctrl, B, K))
    got = objects_loop.simulate_objects(sc)
    assert np.abs(got.activations - ref.activations).max() <= 1e-5  # measured: 0
    np.testing.assert_allclose(got.estimates, ref.estimates, rtol=0, atol=1e-6)


# -- the files ----------------------------------------------------------------------

def test_the_same_scenario_gives_the_same_file(tmp_path) -> None:
    a, b, c = tmp_path / "a.fmu", tmp_path / "b.fmu", tmp_path / "c.fmu"
    build_fmu(scenario(), "plant", a, platforms=("linux64",))
    build_fmu(scenario(), "plant", b, platforms=("linux64",))
    build_fmu(scenario(seed=7), "plant", c, platforms=("linux64",))
    assert a.read_bytes() == b.read_bytes()
    assert read_model_description(str(a)).guid != read_model_description(str(c)).guid
    with zipfile.ZipFile(a) as z:
        listed = set(z.namelist())
    assert {"modelDescription.xml", "binaries/linux64/magman_plant.so",
            "sources/plant.c", "sources/random.c", "sources/fmu_model.h"} <= listed


@pytest.mark.skipif(shutil.which("x86_64-w64-mingw32-gcc") is None,
                    reason="no mingw-w64 (Debian gcc-mingw-w64-x86-64): win64 not built")
def test_win64_binaries_export_the_fmi_functions(tmp_path) -> None:
    for part in ("plant", "controller"):
        out = tmp_path / f"{part}.fmu"
        report = build_fmu(scenario(), part, out)
        assert report["platforms"] == ["linux64", "win64"]
        with zipfile.ZipFile(out) as z:
            dll = z.read(f"binaries/win64/magman_{part}.dll")
        assert dll[:2] == b"MZ"  # a PE image
        (tmp_path / "x.dll").write_bytes(dll)
        dump = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(tmp_path / "x.dll")],
                              capture_output=True, text=True).stdout
        exports = dump[dump.index("[Ordinal/Name Pointer] Table"):]
        for fn in ("fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal",
                   "fmi2GetFMUstate"):
            assert fn in exports
        assert "mm_step" not in exports and "mm_plant_advance" not in exports
        # nothing but Windows' own libraries: the DLL loads on a machine without mingw
        dlls = {line.split(":")[1].strip().lower() for line in dump.splitlines()
                if "DLL Name:" in line}
        assert dlls <= {"kernel32.dll", "msvcrt.dll"}, dlls


@pytest.mark.skipif(shutil.which("x86_64-w64-mingw32-gcc") is None,
                    reason="no mingw-w64 (Debian gcc-mingw-w64-x86-64): win64 not built")
def test_the_c_core_compiles_for_win64_under_the_strict_flags(tmp_path) -> None:
    # mingw-w64's headers are not glibc's: its isfinite macro expands a float branch
    # that -Wconversion rejects for a double.  Every source, the host build's flags.
    from magman.firmware.host import WARNINGS
    from magman.firmware.sources import FIRMWARE_DIR

    sources = sorted((FIRMWARE_DIR / "src").glob("*.c"))
    assert len(sources) >= 10
    for src in sources:
        proc = subprocess.run(["x86_64-w64-mingw32-gcc", *WARNINGS, "-O2", "-c",
                               f"-I{FIRMWARE_DIR / 'include'}", str(src),
                               "-o", str(tmp_path / f"{src.stem}.o")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, f"{src.name}: {proc.stderr}"


@pytest.mark.parametrize("argv,needle", [
    (["natural_oscillation_rendered", "--part", "plant"], "sensor.mode = 'rendered'"),
    (["faults_outliers", "--part", "plant"], "[faults] are active"),
    (["two_ball_sync", "--part", "controller"], "controller.kind = 'sync_oscillation'"),
    (["natural_oscillation", "--part", "both"], "invalid choice: 'both'"),
])
def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, argv, needle) -> None:
    out = tmp_path / "x.fmu"
    proc = subprocess.run([sys.executable, "-m", "magman.cli", "fmu", *argv, "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_writes_the_fmu_and_says_what(tmp_path) -> None:
    out = tmp_path / "plant.fmu"
    proc = subprocess.run([sys.executable, "-m", "magman.cli", "fmu", "natural_oscillation",
                           "--part", "plant", "--out", str(out), "--no-win64", "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    import json

    report = json.loads(proc.stdout)
    assert report["platforms"] == ["linux64"] and report["part"] == "plant"
    assert validate_fmu(str(out)) == []
