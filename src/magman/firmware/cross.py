"""The firmware's cross build and its emulation: the target ELFs, the vector runner, QEMU.

``make`` in the firmware directory cross-compiles with ``arm-none-eabi-gcc`` for
the STM32F4 (Cortex-M4F) into :func:`magman.firmware.sources.build_dir`: the
vector runner (:func:`build_vectors_elf`) and the controller device
(:func:`build_pil_elf`).  :func:`run_qemu` runs a semihosting ELF on QEMU's
:data:`QEMU_MACHINE` with ``-icount``; :func:`parse_runner_output` reads the
runner's report (the host build of the same runner: :func:`build_host_runner`).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

from magman.firmware import sources
from magman.firmware.host import C_SOURCES, WARNINGS, compiler
from magman.params import ParameterError

QEMU_MACHINE = "netduinoplus2"
"""QEMU's STM32F405 board (Cortex-M4F, the STM32F407 Discovery's flash and SRAM map)."""

ICOUNT_SHIFT = 9
"""QEMU -icount shift: every instruction advances the virtual clock by 2^9 ns."""
SEMIHOSTING = ("-semihosting-config", "enable=on,target=native")
"""QEMU's options for the semihosting ELFs (the vector runners' output on the host's stdout)."""


def cross_compiler() -> str | None:
    """arm-none-eabi-gcc, if installed."""
    return shutil.which("arm-none-eabi-gcc")


def qemu_arm() -> str | None:
    """qemu-system-arm, if installed."""
    return shutil.which("qemu-system-arm")


def qemu_command(elf: Path, *options: str, serial: str = "none") -> list[str]:
    """qemu-system-arm on :data:`QEMU_MACHINE` with no display, ``options``, ``elf``."""
    return [qemu_arm() or "qemu-system-arm", "-M", QEMU_MACHINE, "-nographic", "-monitor",
            "none", "-serial", serial, *options, "-kernel", str(elf)]


def make_target(target: str, build: Path, extra: str = "") -> Path:
    """``make`` a firmware target with ``BUILD=build`` (and ``EXTRA`` flags); ``build``."""
    cmd = ["make", "-s", "-C", str(sources.FIRMWARE_DIR), target, f"BUILD={build}"]
    if extra:
        cmd.append(f"EXTRA={extra}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    return build


def build_vectors_elf(vectors_c: Path, build: Path, extra: str = "") -> Path:
    """Cross-compile the vector runner with ``vectors_c`` into ``build/vectors.elf``."""
    sources.create_build_dir(build)
    target = build / "vectors.c"
    if Path(vectors_c).resolve() != target.resolve():
        shutil.copyfile(vectors_c, target)
    elf = build / "vectors.elf"
    elf.unlink(missing_ok=True)
    make_target("cross-vectors", build, extra)
    return elf


def build_host_runner(vectors_c: Path, out: Path) -> Path:
    """Compile the vector runner for the host with the strict flags."""
    cc = compiler()
    if cc is None:
        raise ParameterError("no C compiler found (set CC or install cc)")
    fw = sources.FIRMWARE_DIR
    src = fw / "src"
    cmd = [cc, *WARNINGS, "-O2", f"-I{fw / 'include'}", f"-I{fw / 'tests'}",
           "-o", str(out), str(fw / "tests" / "runner.c"),
           str(fw / "tests" / "run_host.c"), str(vectors_c),
           *[str(src / s) for s in C_SOURCES], "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"host runner build failed:\n{proc.stderr[:4000]}")
    return out


def parse_runner_output(text: str) -> dict[str, Any]:
    """Groups ``{name: (passed, total)}``, totals and (under QEMU) instruction counts."""
    groups: dict[str, tuple[int, int]] = {}
    out: dict[str, Any] = {"groups": groups, "max_step_ticks": {}, "max_step_at": {}}
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0].startswith("calib_"):
            k, v = parts[0].split("=")
            out[k] = int(v)
        elif parts[0] == "max_step_count":
            out["max_step_ticks"][parts[1]] = int(parts[2])
            out["max_step_at"][parts[1]] = int(parts[4])
        elif parts[0] == "PASS":
            p, t = parts[1].split("/")
            out["passed"], out["total"] = int(p), int(t)
        elif len(parts) >= 2 and "/" in parts[1]:
            p, t = parts[1].split("/")
            groups[parts[0]] = (int(p), int(t))
    if "calib_spin_ticks" in out:
        per = (out["calib_spin_ticks"] - out["calib_overhead_ticks"]) / \
            out["calib_spin_instructions"]
        out["ticks_per_instruction"] = per
        out["max_step_instructions"] = {k: int(round(v / per))
                                        for k, v in out["max_step_ticks"].items()}
    return out


def run_qemu(elf: Path, timeout_s: float = 600.0) -> str:
    """Run a semihosting ELF under qemu-system-arm with -icount; its output."""
    if qemu_arm() is None:
        raise ParameterError("qemu-system-arm not found")
    cmd = qemu_command(elf, *SEMIHOSTING, "-icount", f"shift={ICOUNT_SHIFT},align=off,sleep=off")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    return proc.stdout + proc.stderr


def elf_sizes(elf: Path) -> dict[str, int]:
    """Flash (text + data initialisers) and RAM (data + bss + stack) of an ELF [bytes]."""
    proc = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True,
                          text=True, check=True)
    sec: dict[str, int] = {}
    for line in proc.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith("."):
            sec[parts[0]] = int(parts[1])
    flash = sum(sec.get(s, 0) for s in (".isr_vector", ".text", ".ARM.exidx", ".data"))
    ram = sum(sec.get(s, 0) for s in (".data", ".bss", ".stack"))
    return {"flash_bytes": flash, "ram_bytes": ram, **{f"section{k}": v for k, v in sec.items()}}


def build_pil_elf(build: Path | None = None) -> Path:
    """Cross-compile the controller device firmware (``pil.elf`` in ``build`` or build_dir())."""
    build = sources.create_build_dir(build or sources.build_dir())
    make_target("cross-pil", build)
    return build / "pil.elf"
