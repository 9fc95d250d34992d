"""A cycle bound of one control step on the Cortex-M4: an instruction trace under QEMU.

:func:`trace_step` counts every instruction QEMU executes inside one ``mm_step``
(the vector runner brackets it) and charges each the documented worst case of
its instruction (:func:`instruction_cycles`, the Cortex-M4 TRM's timings).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

from magman.firmware.cross import SEMIHOSTING, qemu_command

# Cortex-M4 instruction timings (ARM Cortex-M4 TRM r0p1, Table 3-1; FPU: Table 7-1),
# the upper end of each range, zero-wait-state memory (the STM32F4's ART accelerator
# hitting; flash wait states on a miss are not included).
_BRANCH = 4  # 1 + P, pipeline refill P <= 3
_TIMING = {
    "vdiv": 14, "vsqrt": 14, "vmla": 3, "vmls": 3, "vnmla": 3, "vnmls": 3, "vfma": 3,
    "vfms": 3, "vfnma": 3, "vfnms": 3, "vldr": 2, "vstr": 2, "ldr": 2, "ldrb": 2,
    "ldrh": 2, "ldrsb": 2, "ldrsh": 2, "str": 2, "strb": 2, "strh": 2, "ldrd": 3,
    "strd": 3, "mla": 2, "mls": 2, "sdiv": 12, "udiv": 12, "mrs": 2, "dsb": 4, "isb": 4,
}


def _reg_count(args: str) -> int:
    """Registers in a {..} list, ranges and D registers (two words) included."""
    inner = args[args.find("{") + 1:args.find("}")]
    n = 0
    for part in inner.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            k = int(b.strip()[1:]) - int(a.strip()[1:]) + 1
        else:
            k = 1
        n += 2 * k if part.startswith("d") else k
    return n


def instruction_cycles(text: str) -> int:
    """Upper bound of one instruction's cycles from its disassembly (mnemonic args)."""
    parts = text.split(None, 1)
    mnem = parts[0].split(".")[0].lower()
    args = parts[1] if len(parts) > 1 else ""
    base = mnem
    # strip condition codes and the s suffix for the lookup
    for suffix in ("eq", "ne", "cs", "cc", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt",
                   "gt", "le", "al"):
        if base.endswith(suffix) and base[:-2] in _TIMING:
            base = base[:-2]
    if mnem in ("push", "pop", "ldm", "ldmia", "ldmdb", "stm", "stmia", "stmdb", "vpush",
                "vpop", "vldmia", "vstmia", "vldmdb", "vstmdb", "vldm", "vstm"):
        n = 1 + _reg_count(args)
        return n + (_BRANCH - 1 if "pc" in args else 0)
    if mnem.startswith(("b", "cb")) and mnem not in ("bic", "bics", "bfi", "bfc"):
        return _BRANCH
    if mnem in ("ldr",) and args.split(",")[0].strip() == "pc":
        return 2 + _BRANCH - 1
    if mnem.startswith(("mov", "add")) and args.split(",")[0].strip() == "pc":
        return _BRANCH
    return _TIMING.get(base, _TIMING.get(mnem, 1))


def returns_ok(addr: dict[str, int]) -> bool:
    """The symbols trace_step needs are there."""
    return "mm_step" in addr


def trace_step(elf: Path, timeout_s: float = 600.0) -> dict[str, Any]:
    """Exact instructions and a cycle bound of the one mm_step the runner brackets.

    Runs a runner built with ``VEC_TRACE_CASE``/``VEC_TRACE_TICK`` under QEMU with
    one instruction per translation block and the execution log (``-d
    exec,nochain``) streamed through a pipe; every executed PC between the
    markers is counted, and each is charged the documented worst-case cycles of
    its instruction (:func:`instruction_cycles`).
    """
    import bisect
    import collections
    import re
    import tempfile

    nm = subprocess.run(["arm-none-eabi-nm", "-n", str(elf)], capture_output=True, text=True,
                        check=True).stdout
    syms = [(int(p[0], 16) & ~1, p[2]) for p in map(str.split, nm.splitlines())
            if len(p) >= 3 and p[1] in "tTwW"]
    addr = {n: a for a, n in syms}
    begin, end = addr["vec_marker_begin"], addr["vec_marker_end"]
    if not returns_ok(addr):
        raise RuntimeError("the ELF has no mm_step")
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    ins = {}
    for line in dis.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(\S.*)$", line)
        if m:
            ins[int(m.group(1), 16)] = m.group(2).split(";")[0].split("@")[0].strip()
    # exactly mm_step: from its entry to the return into the runner (the address
    # after a "bl <mm_step>")
    step_pc = addr["mm_step"]
    order = sorted(ins)
    returns = {order[i + 1] for i, a in enumerate(order[:-1])
               if ins[a].startswith("bl") and f"{step_pc:x} <mm_step>" in ins[a]}
    hist: collections.Counter = collections.Counter()
    with tempfile.TemporaryDirectory() as d:
        fifo = os.path.join(d, "trace")
        os.mkfifo(fifo)
        q = subprocess.Popen(qemu_command(elf, *SEMIHOSTING, "-singlestep", "-d", "exec,nochain",
                                          "-D", fifo),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        inside = armed = False
        try:
            with open(fifo) as f:
                for line in f:
                    i = line.find("[")
                    if i < 0:
                        continue
                    pc = int(line[i + 10:i + 18], 16)
                    if pc == begin:
                        armed = True
                    elif armed and not inside and pc == step_pc:
                        inside = True
                    if inside and pc in returns:
                        break
                    if pc == end:
                        break
                    if inside:
                        hist[pc] += 1
        finally:
            q.kill()
            q.wait(timeout=timeout_s)
    starts = [a for a, _ in syms]
    by_fn: collections.Counter = collections.Counter()
    cycles = 0
    for pc, c in hist.items():
        by_fn[syms[bisect.bisect_right(starts, pc) - 1][1]] += c
        cycles += c * instruction_cycles(ins.get(pc, "nop"))
    return {"instructions": int(sum(hist.values())), "cycles_bound": int(cycles),
            "by_function": dict(by_fn.most_common())}
