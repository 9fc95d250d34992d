"""The firmware's configuration layout and ctypes structures against the compiled C.

One field table (firmware/config_fields.toml) is the layout of the flat
configuration on both sides: magman.firmware.layout reads it, and
include/magman_cfg.h is generated from it.  These tests check that the committed
header is the generator's output, then compile a C program with the host
compiler that prints what the C actually sees (every MM_CFG_* offset, the
capacities, sizeof/offsetof of the structures Python mirrors with ctypes, the
fault bits and kind codes) and compare it with the table and the bindings: an
independent reading of the layout (the C compiler's), not the table against
itself.
"""

import ctypes
import importlib.util
import re
import subprocess
from pathlib import Path

import pytest

from magman import firmware as fw
from magman.firmware import layout

ROOT = Path(__file__).resolve().parents[1]
STRUCTS = {"mm_command_t": fw.CCommand, "mm_measurement_t": fw.CMeasurement,
           "mm_alloc_params_t": fw.CAllocParams, "mm_alloc_result_t": fw.CAllocResult}

# Every public name magman.firmware had as one module (before it became a package).
OLD_NAMES = (
    "BUILD_DIR_ENV CAllocParams CAllocResult CAllocator CCommand CControlStep CMeasurement "
    "CONFIG_FIELDS CONFIG_SIZE CONTROLLER_KINDS ESTIMATOR_KINDS FAULT_BITS FIRMWARE_DIR "
    "ICOUNT_SHIFT MAX_BALLS MAX_COILS MAX_MEAS MSG_CONFIG MSG_MEASUREMENT MSG_STEP PACKAGED "
    "PILControlStep QEMU_MACHINE QUICK_CASES STEP_CASES U32 WARNINGS activation_tolerance "
    "allocation_tolerance build_dir build_host_library build_host_runner build_pil_elf "
    "build_vectors_elf compiler config_array cross_compiler decode_step elf_sizes "
    "encode_config encode_measurement estimator_memory gain_matrix_c gain_tolerance "
    "host_library_path instruction_cycles kernel_vectors library parse_runner_output qemu_arm "
    "recorded_inputs returns_ok run_qemu sources_hash step_case_scenario step_error_bounds "
    "step_vectors trace_step weights_to_activations_c write_vectors_c _inject_nan").split()
# ... of which the test vectors' moved above the loops, to magman.firmware_vectors (they
# come from simulate()): the old path still gives them, with a warning, for one release
MOVED = {"QUICK_CASES", "STEP_CASES", "kernel_vectors", "recorded_inputs", "step_case_scenario",
         "step_vectors", "write_vectors_c", "_inject_nan"}


def test_the_package_keeps_every_name_and_finds_the_checkouts_sources():
    import magman.firmware_vectors as fv

    assert [n for n in OLD_NAMES if n not in MOVED and not hasattr(fw, n)] == []
    for n in sorted(MOVED):
        with pytest.warns(DeprecationWarning, match=f"magman.firmware_vectors.{n}"):
            assert getattr(fw, n) is getattr(fv, n)
    # in a checkout the sources are firmware/ beside tests/ (the path logic moved one
    # level down with the package; tests/test_wheel.py checks the installed case)
    assert not fw.PACKAGED
    assert fw.FIRMWARE_DIR == ROOT / "firmware"
    assert (fw.FIRMWARE_DIR / layout.TABLE_NAME).is_file()


def test_committed_header_is_what_the_generator_makes_of_the_table():
    text = layout.render_header(layout.load_layout())
    assert layout.header_path().read_text(encoding="utf-8") == text, \
        "firmware/include/magman_cfg.h is stale: run python firmware/generate_header.py"
    spec = importlib.util.spec_from_file_location("generate_header",
                                                  ROOT / "firmware" / "generate_header.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.main(["--check"]) == 0
    # the offsets are defined in the generated header only, never by hand elsewhere
    for h in (fw.FIRMWARE_DIR / "include").glob("*.h"):
        if h.name != layout.HEADER_NAME:
            assert not re.search(r"#define\s+MM_(CFG_\w+|MAX_BALLS|MAX_COILS)\b", h.read_text()), h


def test_the_python_side_is_the_tables():
    t = layout.load_layout()
    assert fw.CONFIG_FIELDS == tuple((f.name, f.width) for f in t.fields)
    assert fw.CONFIG_SIZE == t.size == sum(f.width for f in t.fields)
    assert (fw.MAX_BALLS, fw.MAX_COILS) == (t.constants["MM_MAX_BALLS"],
                                            t.constants["MM_MAX_COILS"])
    # offsets are the running sum of the widths, in table order
    off = 0
    for f in t.fields:
        assert fw.OFFSET[f.name] == f.offset == off
        off += f.width
    assert dict(fw.CONFIG_FIELDS)["coil_xy"] == 2 * fw.MAX_COILS


def _c_program() -> str:
    lines = ["#include <stddef.h>", "#include <stdio.h>", '#include "magman_fw.h"',
             '#define P(x) printf("%s %ld\\n", #x, (long)(x));',
             '#define S(t) printf("sizeof %s %lu\\n", #t, (unsigned long)sizeof(t));',
             '#define O(t, m) printf("offsetof %s %s %lu %lu\\n", #t, #m, '
             '(unsigned long)offsetof(t, m), (unsigned long)sizeof(((t *)0)->m));',
             "int main(void)", "{"]
    names = ["MM_MAX_BALLS", "MM_MAX_COILS", "MM_CFG_MAX", "MM_MAX_MEAS"]
    names += [f.c_name for f in layout.FIELDS]
    names += [f"MM_FAULT_{b.upper()}" for b in fw.FAULT_BITS]
    names += [f"MM_EST_{k.upper()}" for k in fw.ESTIMATOR_KINDS]
    names += [f"MM_CTRL_{k.upper()}" for k in fw.CONTROLLER_KINDS]
    lines += [f"    P({n})" for n in names]
    for cname, cls in STRUCTS.items():
        lines.append(f"    S({cname})")
        lines += [f"    O({cname}, {m})" for m, *_ in cls._fields_]
    return "\n".join(lines + ["    return 0;", "}", ""])


@pytest.fixture(scope="module")
def compiled(tmp_path_factory) -> dict:
    cc = fw.compiler()
    if cc is None:
        pytest.skip("no host C compiler (cc/gcc/clang)")
    d = tmp_path_factory.mktemp("layout")
    (d / "layout.c").write_text(_c_program())
    exe = d / "layout"
    subprocess.run([cc, *fw.WARNINGS, f"-I{fw.FIRMWARE_DIR / 'include'}", "-o", str(exe),
                    str(d / "layout.c")], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    values, sizes, members = {}, {}, {}
    for line in out.splitlines():
        p = line.split()
        if p[0] == "sizeof":
            sizes[p[1]] = int(p[2])
        elif p[0] == "offsetof":
            members[p[1], p[2]] = (int(p[3]), int(p[4]))
        else:
            values[p[0]] = int(p[1])
    return {"values": values, "sizes": sizes, "members": members}


def test_every_offset_and_width_the_c_compiles_is_the_tables(compiled):
    v = compiled["values"]
    assert v["MM_MAX_BALLS"] == fw.MAX_BALLS and v["MM_MAX_COILS"] == fw.MAX_COILS
    assert v["MM_CFG_MAX"] == fw.CONFIG_SIZE
    fields = layout.FIELDS
    for f, nxt in zip(fields, [*fields[1:], None], strict=True):
        end = v["MM_CFG_MAX"] if nxt is None else v[nxt.c_name]
        assert (v[f.c_name], end - v[f.c_name]) == (f.offset, f.width), f.name
    # configure.c reads every field the table has
    configure = (fw.FIRMWARE_DIR / "src" / "configure.c").read_text()
    assert [f.c_name for f in fields if f.c_name not in configure] == []


def test_the_ctypes_structures_are_the_c_structures(compiled):
    for cname, cls in STRUCTS.items():
        assert compiled["sizes"][cname] == ctypes.sizeof(cls), cname
        for m, *_ in cls._fields_:
            d = getattr(cls, m)
            assert compiled["members"][cname, m] == (d.offset, d.size), (cname, m)


def test_the_codes_crossing_into_c_are_the_headers(compiled):
    v = compiled["values"]
    assert v["MM_MAX_MEAS"] == fw.MAX_MEAS
    assert [v[f"MM_FAULT_{b.upper()}"] for b in fw.FAULT_BITS] == \
        [1 << i for i in range(len(fw.FAULT_BITS))]
    assert {k: v[f"MM_EST_{k.upper()}"] for k in fw.ESTIMATOR_KINDS} == fw.ESTIMATOR_KINDS
    assert {k: v[f"MM_CTRL_{k.upper()}"] for k in fw.CONTROLLER_KINDS} == fw.CONTROLLER_KINDS


GOOD = """
[constants]
MM_MAX_BALLS = { value = 4, doc = "balls" }
[[field]]
name = "a"
width = 1
ctype = "int"
unit = "1"
doc = "first"
[[field]]
name = "b"
width = "3 * MM_MAX_BALLS"
ctype = "float"
unit = "m"
doc = "second"
"""


def test_a_table_gives_running_offsets_and_symbolic_widths():
    t = layout.parse_table(GOOD)
    assert [(f.name, f.offset, f.width, f.width_expr) for f in t.fields] == \
        [("a", 0, 1, "1"), ("b", 1, 12, "3 * MM_MAX_BALLS")]
    assert t.size == 13
    h = layout.render_header(t)
    assert "#define MM_CFG_A 0\n" in h and "#define MM_CFG_B 1\n" in h
    assert "#define MM_CFG_MAX 13 " in h and "#define MM_MAX_BALLS 4 " in h


@pytest.mark.parametrize("old, new, message", [
    ('width = "3 * MM_MAX_BALLS"', 'width = "3 * MM_MAX_COILS"', "'MM_MAX_COILS' is neither"),
    ('width = 1', 'width = 0', "width = 0: must be at least 1"),
    ('name = "b"', 'name = "a"', "name = 'a': appears twice"),
    ('ctype = "float"', 'ctype = "long"', "ctype = 'long'"),
    ('doc = "second"', 'doc = ""', "doc = '': expected one non-empty line"),
    ('unit = "m"', 'units = "m"', "keys"),
])
def test_a_bad_table_is_refused_naming_the_field_and_key(old, new, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        layout.parse_table(GOOD.replace(old, new, 1))
