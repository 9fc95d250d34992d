"""The C99 firmware core (firmware/, magman.firmware): equal to the Python reference.

Every comparison has a tolerance derived from float32 rounding and the
conditioning of the problem at hand (the derivations are the docstrings of
magman.firmware.gain_tolerance, activation_tolerance, allocation_tolerance and
step_error_bounds).  The host library is built with the firmware's strict
flags (C99, -Wall -Wextra -Wconversion -Wdouble-promotion, warnings as
errors); the cross-build and QEMU tests skip without arm-none-eabi-gcc or
qemu-system-arm.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from magman import firmware as fw
from magman import firmware_vectors as fv
from magman.allocation import Allocator
from magman.coilfield import activation_to_weight, gain_matrix, weight_to_activation
from magman.params import ParameterError
from magman.scenario import builtin_scenario, scenario_from_dict
from magman.step import controller_field

pytestmark = pytest.mark.skipif(fw.compiler() is None, reason="no C compiler (cc) found")

SC = builtin_scenario("natural_oscillation")
P = SC.platform
FM = controller_field(SC)
Q = P.coils.f_quad * P.coils.i_max_a**2
C3 = P.coils.f_cubic * P.coils.i_max_a**3
needs_cross = pytest.mark.skipif(fw.cross_compiler() is None or fw.qemu_arm() is None,
                                 reason="arm-none-eabi-gcc or qemu-system-arm not installed")


def f32(a):
    return np.asarray(a, np.float32).astype(float)


def test_host_library_builds_with_warnings_as_errors():
    path = fw.build_host_library(force=True)
    assert path.exists()
    assert "-Werror" in fw.WARNINGS and "-Wconversion" in fw.WARNINGS


def test_an_installed_package_builds_in_the_per_user_cache_keyed_by_its_sources(
        tmp_path, monkeypatch):
    src = tmp_path / "site-packages" / "magman" / "_firmware"
    shutil.copytree(fw.FIRMWARE_DIR, src, ignore=shutil.ignore_patterns("build"))
    monkeypatch.setattr(fw.sources, "FIRMWARE_DIR", src)  # where every build reads it
    monkeypatch.setattr(fw.sources, "PACKAGED", True)
    monkeypatch.delenv(fw.BUILD_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    fw.sources_hash.cache_clear()
    try:
        first = fw.build_dir()
        assert first.parent == tmp_path / "cache" / "magman" / "firmware"
        assert not first.is_relative_to(src.parent)  # never into the installed package
        (src / "src" / "step.c").write_text((src / "src" / "step.c").read_text() + "\n")
        fw.sources_hash.cache_clear()
        assert fw.build_dir() != first  # other sources, another build
        monkeypatch.setenv(fw.BUILD_DIR_ENV, str(tmp_path / "mine"))
        assert fw.build_dir() == tmp_path / "mine"
        assert fw.host_library_path().is_relative_to(tmp_path / "mine")
    finally:
        fw.sources_hash.cache_clear()


def test_gain_kernel_equals_python_within_float32_bound():
    rng = np.random.default_rng(3)
    for _ in range(200):
        pos = f32([*rng.uniform(-0.06, 0.06, 2), rng.uniform(0, 0.01)])
        g = fw.gain_matrix_c(FM.coil_xy, FM.strength, FM.depth_m, pos)
        ref = gain_matrix(FM, pos[None, :])
        tol = fw.gain_tolerance(FM.coil_xy, pos, FM.strength, FM.depth_m)
        assert np.all(np.abs(g - ref) <= tol)
    # the bound is tight enough to matter: a 1e-4 relative error in strength breaks it
    g = fw.gain_matrix_c(FM.coil_xy, FM.strength * (1 + 1e-4), FM.depth_m, pos)
    assert np.any(np.abs(g - ref) > tol)


def test_inverse_map_equals_python_and_is_safe():
    w = f32(np.concatenate([np.linspace(0, 1, 201), [1e-9, 0.999999]]))
    u = fw.weights_to_activations_c(w, Q, C3)
    ref = weight_to_activation(w, P.coils)
    tol = fw.activation_tolerance(w, fw.U32 * w, P.coils)
    assert np.all(np.abs(u - ref) <= tol)
    bad = fw.weights_to_activations_c(np.array([np.nan, -1.0, 2.0, np.inf, -np.inf]), Q, C3)
    assert bad.tolist() == [0.0, 0.0, 1.0, 1.0, 0.0]


def _alloc_pair():
    ca = fw.CAllocator(FM.coil_xy, FM.strength, FM.depth_m, Q, C3,
                       SC.allocation.regularization, SC.allocation.exclusion_radius_m,
                       SC.allocation.max_iterations)
    return ca, Allocator(FM, P.coils, SC.allocation)


@pytest.mark.parametrize("n_balls", [1, 2])
def test_allocation_equals_python_within_conditioning_bound(n_balls):
    rng = np.random.default_rng(7 + n_balls)
    ca, pa = _alloc_pair()
    lam = SC.allocation.regularization
    for i in range(150):
        pos = f32(np.column_stack([rng.uniform(-0.05, 0.05, (n_balls, 2)), np.zeros(n_balls)]))
        f = f32(rng.uniform(-0.25, 0.25, (n_balls, 2)))
        warm = i % 3 != 0
        r = ca.solve(pos, f, warm_start=warm)
        rp = pa.solve(pos, f, warm_start=warm)
        u = np.array(r.activations[:16])
        assert np.all((u >= 0) & (u <= 1))
        ub = pa.upper_bounds(pos)
        assert np.all(u[ub == 0] == 0)
        w = activation_to_weight(rp.activations, P.coils)
        G = pa.gain_matrix(pos)
        dG = np.vstack([fw.gain_tolerance(FM.coil_xy, q, FM.strength, FM.depth_m) for q in pos])
        dw = fw.allocation_tolerance(G, f.ravel(), w, ub, lam, dG, fw.U32 * np.abs(f).max())
        tol = np.where(ub > 0, fw.activation_tolerance(w, dw, P.coils), 4 * fw.U32)
        assert np.all(np.abs(u - rp.activations) <= tol), i


def test_allocation_nonfinite_input_switches_all_off():
    ca, _ = _alloc_pair()
    for pos, f in (([np.nan, 0, 0], [0.1, 0]), ([0, 0, 0], [np.inf, 0])):
        r = ca.solve(np.array([pos]), np.array([f]))
        assert np.array(r.activations[:16]).tolist() == [0.0] * 16
        assert r.flag >= 2  # bad input: all off, warm start forgotten
    # absurd but finite: the gains underflow to 0, so do the weights (no NaN anywhere)
    r = ca.solve(np.array([[1e30, 0, 0]]), np.array([[0.1, 0]]))
    assert np.array(r.activations[:16]).tolist() == [0.0] * 16


def _inputs(scenario):
    return fv.recorded_inputs(scenario)


@pytest.mark.parametrize("case", fv.QUICK_CASES, ids=[c[0] for c in fv.QUICK_CASES])
def test_step_equals_python_step_tick_by_tick(case):
    name, base, over, dur = case
    sc = fv.step_case_scenario(base, over, dur)
    inputs = _inputs(sc)
    if name == "faults_nan":
        inputs = fv._inject_nan(inputs)
    v = fv.step_vectors(sc, inputs)
    cs = fw.CControlStep(sc)
    for i, (t, ms, st) in enumerate(inputs):
        c = cs.step(t, ms, driver_status=st)
        assert c.all_off == v["all_off"][i], i
        assert np.all(np.isfinite(c.activations))
        assert np.all((c.activations >= 0) & (c.activations <= 1))
        assert np.all(np.abs(c.activations - v["expected"][i]) <= v["tol"][i]), i
    assert v["ill_posed"].mean() < 0.05
    if name == "faults_ball_lost":
        assert v["all_off"].any()  # the fault is exercised: coils off, then re-acquired
        assert not v["all_off"][-1]


def test_two_frames_in_one_tick_reach_the_c_step_as_they_are():
    """A camera that catches up delivers two frames in one tick: the C step sees both.

    The binding passes the frames as an array of CMeasurement, so its stride must be
    mm_measurement_t's (it was not: the second frame was read 8 bytes off, its capture
    time garbage, a stale frame and a centimetre of estimate error).  Every delivered
    frame is held back to the next delivery, then both go in one tick.
    """
    from magman.step import ControlStep

    sc = fv.step_case_scenario("natural_oscillation", {}, 0.6)
    inputs, held = [], []
    for t, ms, st in _inputs(sc):
        if ms and not held:
            held, ms = list(ms), []
        elif ms:
            ms, held = held + list(ms), []
        inputs.append((t, ms, st))
    assert sum(len(ms) == 2 for _, ms, _ in inputs) >= 10
    v = fv.step_vectors(sc, inputs)
    ref = ControlStep(sc)
    dx, dv = v["bounds"]["dx_m"], v["bounds"]["dv_m_s"]
    cs = fw.CControlStep(sc)
    for i, (t, ms, st) in enumerate(inputs):
        c, p = cs.step(t, ms, driver_status=st), ref.step(t, ms, driver_status=st)
        assert c.all_off == v["all_off"][i] and set(c.faults) == set(p.faults), i
        assert np.all(np.abs(c.activations - v["expected"][i]) <= v["tol"][i]), i
        if not p.all_off:
            assert np.all(np.abs(c.estimate[:, :2] - p.estimate[:, :2]) <= dx), i
            assert np.all(np.abs(c.estimate[:, 2:] - p.estimate[:, 2:]) <= dv), i


def test_backend_key_parses_and_rejects_bad_values():
    d = {"controller": {"kind": "natural_oscillation", "backend": "c"}}
    sc = scenario_from_dict(d)
    assert sc.controller_backend == "c"
    assert sc.to_dict()["controller"]["backend"] == "c"
    with pytest.raises(ParameterError, match="controller.backend"):
        scenario_from_dict({"controller": {"backend": "fortran"}})
    with pytest.raises(ParameterError, match="controller.kind"):
        fw.CControlStep(builtin_scenario("trajectory_circle"))


def test_c_backend_simulation_is_safe_and_oscillates():
    sc = SC.replace(duration_s=8.0, controller_backend="c")
    from magman.simulation import simulate
    res = simulate(sc)
    assert np.all(np.isfinite(res.activations))
    assert np.all((res.activations >= 0) & (res.activations <= 1))
    ref = simulate(SC.replace(duration_s=8.0))
    for key in ("flat_speed_m_s", "y_rms_m", "estimate_rms_m"):
        a, b = res.metrics().to_dict()[key], ref.metrics().to_dict()[key]
        assert abs(a - b) <= 0.05 * abs(b), key


@pytest.fixture(scope="module")
def quick_vectors(tmp_path_factory):
    d = tmp_path_factory.mktemp("vectors")
    path = d / "vectors.c"
    counts = fv.write_vectors_c(path, fv.QUICK_CASES, loop_s=0.4, n_cold=10)
    return path, counts


def test_vectors_pass_on_the_host(quick_vectors, tmp_path):
    path, counts = quick_vectors
    exe = fw.build_host_runner(path, tmp_path / "run")
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    out = fw.parse_runner_output(proc.stdout)
    assert proc.returncode == 0, proc.stdout
    assert out["passed"] == out["total"] == sum(counts.values())


@needs_cross
def test_vectors_pass_under_qemu_and_step_is_counted(quick_vectors, tmp_path):
    path, counts = quick_vectors
    elf = fw.build_vectors_elf(path, tmp_path / "target")
    out = fw.parse_runner_output(fw.run_qemu(elf))
    assert out["passed"] == out["total"] == sum(counts.values())
    n = out["max_step_instructions"]
    assert set(n) == {c[0] for c in fv.QUICK_CASES}
    assert all(1000 < v < 200_000 for v in n.values())


def test_cycle_table():
    assert fw.instruction_cycles("vdiv.f32\ts0, s1, s2") == 14
    assert fw.instruction_cycles("adds\tr0, #1") == 1
    assert fw.instruction_cycles("ldr\tr0, [r1, #4]") == 2
    assert fw.instruction_cycles("push\t{r4, r5, r6, lr}") == 5
    assert fw.instruction_cycles("pop\t{r4, pc}") == 3 + 3
    assert fw.instruction_cycles("vpush\t{d8-d9}") == 5
    assert fw.instruction_cycles("bne.n\t8000b70 <active_set+0x2b8>") == 4
    assert fw.instruction_cycles("bic\tr0, r0, #1") == 1


@needs_cross
def test_pil_step_in_the_emulated_mcu_equals_python_step():
    sc = fv.step_case_scenario("natural_oscillation", {}, 0.6)
    inputs = _inputs(sc)
    v = fv.step_vectors(sc, inputs)
    pil = fw.PILControlStep(sc, timeout_s=2.0)
    try:
        for i, (t, ms, st) in enumerate(inputs):
            c = pil.step(t, ms, driver_status=st)
            assert c.all_off == v["all_off"][i], i
            # the serial link quantises to 16 bits: half a code more
            assert np.all(np.abs(c.activations - v["expected"][i]) <= v["tol"][i] + 0.5 / 65535)
        assert pil.timeouts == 0
    finally:
        pil.close()


def test_protocol_frames_round_trip():
    from magman.measurement import Measurement
    from magman.protocol import crc32

    m = Measurement(capture_s=0.1, delivery_s=0.12, positions_m=np.array([[0.01, np.nan]]),
                    frame_id=7)
    f = fw.encode_measurement(3, 0.125, [m], 1)
    assert f[2] == fw.MSG_MEASUREMENT and len(f) == 12 + 16 + 12 + 8
    assert crc32(f[:-4]) == int.from_bytes(f[-4:], "little")
    cfg = fw.encode_config(4, np.zeros(10), 0.0, np.array([[0.0, 0.0]]))
    assert len(cfg) == 12 + 12 + 80 + 8
    with pytest.raises(ValueError):
        fw.decode_step(f)
