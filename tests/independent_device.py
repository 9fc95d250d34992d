#!/usr/bin/env python3
"""A coil-module endpoint written from docs/protocol.md (version 2) alone.

This is the "independent implementation" of the device side: it was written by
reading the specification only, the way a module's firmware author would, and it
imports nothing from magman (standard library, plus ``cobs`` for the serial
framing). Where the page left a choice open, the reading taken is noted at the
code and listed in the report of the task that wrote it.

Run as a process (one long-lived "powered" endpoint)::

    python tests/independent_device.py --udp 0 --modules 4 --coils-per-module 4 \
        --json-log dev.jsonl
    python tests/independent_device.py --serial --modules 1 --coils-per-module 16 \
        --json-log dev.jsonl

The first line on stdout is JSON: ``{"udp": PORT, "serial": "/dev/pts/N",
"control": PORT, "boot_id": ...}``. The control port (UDP on 127.0.0.1) takes one
JSON object per datagram and answers one JSON object (see ``Endpoint.control``):
go silent for a module, forge, delay or duplicate its ACKs, speak another version,
reboot, report the state. Every applied command, switch-off, watchdog trip, ACK
and ERROR is written to ``--json-log`` as one JSON line with ``t`` =
``time.monotonic()`` [s] of this process (CLOCK_MONOTONIC, the same clock a test
process reads).

Times are seconds (``float``, CLOCK_MONOTONIC) unless named ``*_us`` (µs, the
PC's clock, echoed only).
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import secrets
import select
import signal
import socket
import struct
import sys
import time
import tty
import zlib
from dataclasses import dataclass, field
from typing import Any

# --- constants of the specification (§2, §4, §6, §7, §15) ---------------------------
MAGIC = 0x4D
VERSION = 2
T_COMMAND, T_ACK, T_POSITIONS, T_IMAGE, T_ERROR = 0x01, 0x02, 0x03, 0x04, 0x08
FLAG_ALL_OFF = 0x01
ST_OUTPUTS_OFF, ST_WATCHDOG_TRIPPED, ST_CURRENTS_VALID, ST_NEW_SESSION = 1, 2, 4, 8
WATCHDOG_S = 0.050
SESSION_IDLE_S = 0.050
MAX_DEVICE_FRAME = 548
# §2 gives "<= 552 + 1" for a COBS-encoded 548-byte frame (the exact worst case is 551):
# the firmware's receive buffer takes the documented figure.
MAX_COBS_PACKET = 552
I_MAX_MA = 420.0  # i_max = 0.42 A (§3), for the simulated current measurement
MASK32 = 0xFFFFFFFF
REASONS = {1: "BAD_VERSION", 2: "BAD_TYPE", 3: "BAD_LENGTH", 4: "BAD_MODULE",
           5: "BAD_COIL_COUNT", 6: "BAD_FIELD", 7: "SESSION_BUSY"}
R_BAD_VERSION, R_BAD_TYPE, R_BAD_LENGTH, R_BAD_MODULE = 1, 2, 3, 4
R_BAD_COIL_COUNT, R_BAD_FIELD, R_SESSION_BUSY = 5, 6, 7
FOREIGN_SESSION = 0x5E55104D  # the holder named by the "refuse" knob's SESSION_BUSY
ACK_MODES = ("normal", "none", "seq_ahead_1000", "seq_behind_50", "replay_behind_50",
             "stale_host_time", "wrong_cmd_seq", "wrong_session", "duplicate", "replay_last",
             "bad_crc")


# --- frames ---------------------------------------------------------------------------
def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC of ``data`` (zlib's), §2."""
    return zlib.crc32(data) & MASK32


def seal(body: bytes) -> bytes:
    """Append the little-endian CRC-32 of ``body``."""
    return body + struct.pack("<I", crc32(body))


def newer(a: int, b: int) -> bool:
    """RFC 1982: ``a`` is newer than ``b`` (u32 serial numbers), §1."""
    return 0 < ((a - b) & MASK32) < 0x80000000


def command_frame(seq: int, session: int, host_time_us: int, module: int, codes: list[int],
                  *, all_off: bool = False, version: int = VERSION, flags: int | None = None,
                  reserved: int = 0, n_coils: int | None = None) -> bytes:
    """A version-2 COMMAND (§3); the keyword arguments forge bad ones for tests."""
    fl = (FLAG_ALL_OFF if all_off else 0) if flags is None else flags
    k = len(codes) if n_coils is None else n_coils
    body = struct.pack("<BBBBIIIBBH", MAGIC, version, T_COMMAND, fl, seq & MASK32,
                       session & MASK32, host_time_us & MASK32, module, reserved, k)
    body += struct.pack(f"<{len(codes)}H", *codes)
    return seal(body)


def v1_command_frame(seq: int, host_time_us: int, codes: list[int], *,
                     all_off: bool = False) -> bytes:
    """A version-1 COMMAND (§14): 8 host_time, 12 K, 14 codes; 18 + 2K bytes."""
    body = struct.pack("<BBBBIIH", MAGIC, 1, T_COMMAND, FLAG_ALL_OFF if all_off else 0,
                       seq & MASK32, host_time_us & MASK32, len(codes))
    return seal(body + struct.pack(f"<{len(codes)}H", *codes))


def ack_frame(seq: int, session: int, cmd_seq: int, host_time_us: int, boot_id: int,
              module: int, status: int, rx_errors: int, currents_ma: list[int] | None,
              *, version: int = VERSION) -> bytes:
    """A version-2 ACK (§4): 34 + 2K bytes with currents, 34 without."""
    cur = currents_ma or []
    body = struct.pack("<BBBBIIIIIBBHH", MAGIC, version, T_ACK, 0, seq & MASK32,
                       session & MASK32, cmd_seq & MASK32, host_time_us & MASK32,
                       boot_id & MASK32, module, status, rx_errors & 0xFFFF, len(cur))
    return seal(body + struct.pack(f"<{len(cur)}h", *cur))


def v1_ack_frame(seq: int, cmd_seq: int, host_time_us: int, status: int, rx_errors: int,
                 currents_ma: list[int] | None) -> bytes:
    """A version-1 ACK (§14): 8 cmd_seq, 12 host_time, 16 status, 18 rx_errors, 20 n, 22 i16."""
    cur = currents_ma or []
    body = struct.pack("<BBBBIIIBBHH", MAGIC, 1, T_ACK, 0, seq & MASK32, cmd_seq & MASK32,
                       host_time_us & MASK32, status, 0, rx_errors & 0xFFFF, len(cur))
    return seal(body + struct.pack(f"<{len(cur)}h", *cur))


def error_frame(seq: int, reason: int, module: int, version_min: int, version_max: int,
                boot_id: int, detail: int, rejected: bytes) -> bytes:
    """An ERROR (§6): 40 bytes, byte 1 = the sender's highest version."""
    echo = bytes(rejected[:16]).ljust(16, b"\0")
    body = struct.pack("<BBBBIBBBBII", MAGIC, version_max, T_ERROR, 0, seq & MASK32, reason,
                       module, version_min, version_max, boot_id & MASK32, detail & MASK32)
    return seal(body + echo)


def crc_ok(frame: bytes) -> bool:
    """Whether the last 4 bytes are the CRC of the rest (and the frame is long enough)."""
    return len(frame) >= 12 and struct.unpack_from("<I", frame, len(frame) - 4)[0] == crc32(
        frame[:-4])


def parse_command(frame: bytes) -> dict[str, Any]:
    """Decode a version-2 COMMAND (no checks beyond the layout)."""
    (_, version, _, flags, seq, session, host_time_us, module, reserved,
     n_coils) = struct.unpack_from("<BBBBIIIBBH", frame, 0)
    codes = list(struct.unpack_from(f"<{(len(frame) - 24) // 2}H", frame, 20))
    return {"version": version, "flags": flags, "all_off": bool(flags & FLAG_ALL_OFF),
            "seq": seq, "session": session, "host_time_us": host_time_us, "module": module,
            "reserved": reserved, "n_coils": n_coils, "codes": codes}


def parse_ack(frame: bytes) -> dict[str, Any]:
    """Decode a version-2 ACK."""
    (_, version, typ, flags, seq, session, cmd_seq, host_time_us, boot_id, module, status,
     rx_errors, n) = struct.unpack_from("<BBBBIIIIIBBHH", frame, 0)
    cur = list(struct.unpack_from(f"<{n}h", frame, 30))
    return {"version": version, "type": typ, "flags": flags, "seq": seq, "session": session,
            "cmd_seq": cmd_seq, "host_time_us": host_time_us, "boot_id": boot_id,
            "module": module, "status": status, "rx_errors": rx_errors, "currents_ma": cur,
            "crc_ok": crc_ok(frame), "length": len(frame)}


def parse_error(frame: bytes) -> dict[str, Any]:
    """Decode an ERROR."""
    (_, version, typ, flags, seq, reason, module, vmin, vmax, boot_id,
     detail) = struct.unpack_from("<BBBBIBBBBII", frame, 0)
    return {"version": version, "type": typ, "flags": flags, "seq": seq, "reason": reason,
            "reason_name": REASONS.get(reason, "?"), "module": module, "version_min": vmin,
            "version_max": vmax, "boot_id": boot_id, "detail": detail,
            "echo": bytes(frame[20:36]), "crc_ok": crc_ok(frame), "length": len(frame)}


def draw_boot_id() -> int:
    """A random non-zero u32 (§8: a hardware RNG on the STM32F4)."""
    while True:
        b = secrets.randbits(32)
        if b:
            return b


# --- the endpoint as a state machine (no I/O, time passed in) ------------------------
@dataclass
class Out:
    """A frame to send at ``t_send`` to the sender of the frame it answers."""

    t_send: float
    frame: bytes
    dest: Any
    info: dict[str, Any]

    def __lt__(self, other: Out) -> bool:
        return self.t_send < other.t_send


@dataclass
class Module:
    """One board: its coils, session state (§5), watchdog (§7), ACK counter and knobs."""

    mid: int
    k: int
    boot_id: int
    measures_current: bool = True
    session: int = 0
    last_seq: int = 0
    t_applied: float = float("-inf")
    codes: list[int] = field(default_factory=list)
    wd_deadline: float | None = None
    wd_tripped: bool = False  # since this module's previous ACK
    ack_counter: int = 0
    commands_stale: int = 0
    command_seq_gaps: int = 0
    applied: int = 0
    t_last_drive: float | None = None  # last applied command with non-zero codes
    # behaviour knobs (set through the control port)
    silent: bool = False
    refuse: bool = False  # answer SESSION_BUSY (another session holds the module)
    ack_mode: str = "normal"
    ack_delay_s: float = 0.0
    history: dict[int, int] = field(default_factory=dict)  # cmd seq -> host_time_us
    last_ack: bytes | None = None
    arms: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.codes = [0] * self.k

    @property
    def on(self) -> bool:
        """Whether any coil has a non-zero reference."""
        return any(self.codes)


class Endpoint:
    """One endpoint (UDP port or serial line) serving modules 0 … M−1 (§1).

    ``speak`` selects the firmware: 2 (this specification), 1 (a version-1 device, §14:
    applies newer-seq v1 COMMANDs, drops everything else silently) or a future version
    v > 2 (answers every non-v``v`` frame with ERROR BAD_VERSION naming versions v..v).
    """

    def __init__(self, coils: list[int], *, log: Any = None, boot_id: int | None = None,
                 measures_current: bool = True, shared_boot_id: bool = True) -> None:
        self.coils = list(coils)
        self.log_file = log
        self.measures_current = measures_current
        self.shared_boot_id = shared_boot_id
        self.speak = VERSION
        self.version_min = VERSION
        self.boot_id = boot_id or draw_boot_id()
        self._power_up(self.boot_id)

    # -- power ------------------------------------------------------------------------
    def _power_up(self, boot_id: int) -> None:
        self.boot_id = boot_id
        self.modules = [Module(i, k, boot_id if self.shared_boot_id else draw_boot_id(),
                               self.measures_current) for i, k in enumerate(self.coils)]
        self.rx_errors = 0
        self.error_counter = 0
        self.v1_last_seq = 0
        self.v1_ack_counter = 0
        self.v1_applied_once = False

    def reboot(self, now: float, module: int | None = None) -> None:
        """Reset the endpoint (or one module): new boot id, session state, counters lost."""
        if module is None:
            old = [m.boot_id for m in self.modules]
            knobs = [(m.silent, m.ack_mode, m.ack_delay_s) for m in self.modules]
            for m in self.modules:
                self._off(m, now, "reboot")
            self._power_up(draw_boot_id())
            for m, (s, a, d) in zip(self.modules, knobs, strict=True):
                m.silent, m.ack_mode, m.ack_delay_s = s, a, d
            self.log(now, "reboot", module=None, old_boot_ids=old, boot_id=self.boot_id)
        else:
            m = self.modules[module]
            self._off(m, now, "reboot")
            new = Module(m.mid, m.k, draw_boot_id(), m.measures_current)
            new.silent, new.ack_mode, new.ack_delay_s = m.silent, m.ack_mode, m.ack_delay_s
            self.modules[module] = new
            self.log(now, "reboot", module=module, old_boot_ids=[m.boot_id],
                     boot_id=new.boot_id)

    # -- log --------------------------------------------------------------------------
    def log(self, now: float, ev: str, **kw: Any) -> None:
        if self.log_file is not None:
            self.log_file.write(json.dumps({"t": now, "ev": ev, **kw}) + "\n")
            self.log_file.flush()

    # -- outputs ----------------------------------------------------------------------
    def _off(self, m: Module, now: float, why: str) -> None:
        """Zero the module's references; log the switch-off if the coils were on."""
        if m.on:
            silence = None if m.t_last_drive is None else now - m.t_last_drive
            self.log(now, "off", m=m.mid, why=why, since_last_drive_s=silence,
                     since_applied_s=now - m.t_applied)
        m.codes = [0] * m.k

    def tick(self, now: float) -> None:
        """Expire watchdogs (§7): a module that applied nothing for WATCHDOG_S goes off."""
        for m in self.modules:
            if m.wd_deadline is not None and now >= m.wd_deadline:
                m.wd_deadline = None
                # A trip is a switch-off by the watchdog: counted (and flagged in the next
                # ACK) only when the coils were on; after an ALL_OFF there is nothing to trip.
                if m.on:
                    m.wd_tripped = True
                    self.log(now, "watchdog", m=m.mid, since_applied_s=now - m.t_applied,
                             late_s=now - (m.t_applied + WATCHDOG_S))
                    self._off(m, now, "watchdog")

    def next_deadline(self) -> float | None:
        ds = [m.wd_deadline for m in self.modules if m.wd_deadline is not None]
        return min(ds) if ds else None

    # -- receive ----------------------------------------------------------------------
    def handle(self, frame: bytes, now: float, sender: Any = None) -> list[Out]:
        """Handle one received frame (§6 steps 1..9); return the replies."""
        self.tick(now)
        if self.speak == 1:
            return self._handle_v1(frame, now, sender)
        n = len(frame)
        # 1. line noise: no answer
        if n < 12 or not crc_ok(frame) or frame[0] != MAGIC:
            self.rx_errors += 1
            self.log(now, "reject", step=1, n=n)
            return []
        # 2. emergency stop, any version, before any other check
        if frame[2] == T_COMMAND and frame[3] & FLAG_ALL_OFF:
            if frame[1] == VERSION and n >= 20 and frame[16] < len(self.modules):
                targets = [self.modules[frame[16]]]
            else:
                targets = list(self.modules)
            targets = [m for m in targets if not m.silent]
            for m in targets:
                self._off(m, now, "estop")
            self.log(now, "estop", modules=[m.mid for m in targets], version=frame[1])
        # 3. version (a future-version firmware answers v2 here the same way)
        if frame[1] != self.speak:
            return self._answer(now, sender, frame, R_BAD_VERSION, 0xFF, frame[1], step=3)
        if self.speak != VERSION:  # a future firmware: its own frames are not modelled here
            self.log(now, "ignored_own_version", version=frame[1])
            return []
        # 4. type
        if frame[2] == T_ERROR:
            self.rx_errors += 1
            self.log(now, "reject", step=4, type=frame[2])
            return []
        if frame[2] != T_COMMAND:
            return self._answer(now, sender, frame, R_BAD_TYPE, 0xFF, frame[2], step=4)
        # 5. length
        if n > MAX_DEVICE_FRAME or n < 24 or n != 24 + 2 * struct.unpack_from("<H", frame, 18)[0]:
            return self._answer(now, sender, frame, R_BAD_LENGTH, 0xFF, n, step=5)
        # 6. module
        mid = frame[16]
        if mid >= len(self.modules):
            return self._answer(now, sender, frame, R_BAD_MODULE, 0xFF, len(self.modules), step=6)
        m = self.modules[mid]
        if m.silent:  # the module's link is dead: it sees nothing
            seq, _, ht = struct.unpack_from("<III", frame, 4)
            self.log(now, "silent_drop", m=mid, seq=seq, host_time_us=ht,
                     all_off=bool(frame[3] & FLAG_ALL_OFF))
            return []
        c = parse_command(frame)
        c["raw"] = frame
        # 7. reserved fields, session 0 (first offending field in the order listed)
        if c["flags"] & 0xFE:
            return self._answer(now, sender, frame, R_BAD_FIELD, mid, 3, step=7)
        if c["reserved"] != 0:
            return self._answer(now, sender, frame, R_BAD_FIELD, mid, 17, step=7)
        if c["session"] == 0:
            return self._answer(now, sender, frame, R_BAD_FIELD, mid, 8, step=7)
        # 8. coil count
        if c["n_coils"] != m.k:
            return self._answer(now, sender, frame, R_BAD_COIL_COUNT, mid, m.k, step=8)
        if m.refuse:  # as if another PC held the module (§10): refused, not applied
            self.log(now, "refused", m=mid, session=c["session"], seq=c["seq"],
                     holder=FOREIGN_SESSION)
            return self._answer(now, sender, frame, R_SESSION_BUSY, mid, FOREIGN_SESSION,
                                step=9)
        # 9. sessions (§5)
        return self._session(m, c, now, sender)

    def _session(self, m: Module, c: dict[str, Any], now: float, sender: Any) -> list[Out]:
        s, q = c["session"], c["seq"]
        if m.session == 0 or (s != m.session and now - m.t_applied >= SESSION_IDLE_S):
            old = m.session
            m.session, m.last_seq = s, q
            self.log(now, "new_session", m=m.mid, session=s, old_session=old, seq=q)
            return self._apply(m, c, now, sender, new_session=True)
        if s != m.session:
            self.rx_errors += 1
            self.log(now, "refused", m=m.mid, session=s, seq=q, holder=m.session)
            return self._answer(now, sender, c["raw"], R_SESSION_BUSY, m.mid, m.session,
                                step=9, counted=True)
        if c["all_off"]:
            if newer(q, m.last_seq):
                m.last_seq = q
            return self._apply(m, c, now, sender)
        if newer(q, m.last_seq):
            m.command_seq_gaps += ((q - m.last_seq) & MASK32) - 1
            m.last_seq = q
            return self._apply(m, c, now, sender)
        m.commands_stale += 1
        self.log(now, "stale", m=m.mid, session=s, seq=q, last_seq=m.last_seq)
        return []

    def _apply(self, m: Module, c: dict[str, Any], now: float, sender: Any, *,
               new_session: bool = False) -> list[Out]:
        if c["all_off"]:
            self._off(m, now, "all_off")
        else:
            if not any(c["codes"]):
                self._off(m, now, "zero_codes")
            m.codes = list(c["codes"])
            if m.on:
                m.t_last_drive = now
        m.t_applied = now
        m.wd_deadline = now + WATCHDOG_S
        m.applied += 1
        m.history[c["seq"]] = c["host_time_us"]
        if len(m.history) > 2048:
            for key in list(m.history)[:1024]:
                del m.history[key]
        self.log(now, "apply", m=m.mid, session=c["session"], seq=c["seq"],
                 host_time_us=c["host_time_us"], all_off=c["all_off"], codes=m.codes,
                 new_session=new_session)
        # OUTPUTS_OFF: every reference of the module is zero after this command.
        status = (ST_OUTPUTS_OFF if not m.on else 0) | (ST_NEW_SESSION if new_session else 0)
        if m.wd_tripped:
            status |= ST_WATCHDOG_TRIPPED
            m.wd_tripped = False
        cur = None
        if m.measures_current:
            status |= ST_CURRENTS_VALID
            cur = [int(round(q / 65535 * I_MAX_MA)) for q in m.codes]
        outs = self._ack(m, c, now, sender, status, cur)
        self._run_arms(m, c, now)
        return outs

    def _ack(self, m: Module, c: dict[str, Any], now: float, sender: Any, status: int,
             cur: list[int] | None) -> list[Out]:
        mode = m.ack_mode
        if mode == "none":
            self.log(now, "ack_withheld", m=m.mid, cmd_seq=c["seq"])
            return []
        if mode == "replay_last":
            if m.last_ack is None:
                return []
            t = now + m.ack_delay_s
            return [Out(t, m.last_ack, sender, {"ev": "ack", "m": m.mid, "cmd_seq": None,
                                                "mode": mode})]
        session, cmd_seq, ht = c["session"], c["seq"], c["host_time_us"]
        if mode == "seq_ahead_1000":
            cmd_seq = cmd_seq + 1000
        elif mode == "seq_behind_50":
            cmd_seq = cmd_seq - 50
        elif mode == "replay_behind_50":  # a well-formed ACK of the command 50 back
            cmd_seq = cmd_seq - 50
            ht = m.history.get(cmd_seq & MASK32, ht)
        elif mode == "stale_host_time":
            ht = ht - 500_000
        elif mode == "wrong_cmd_seq":
            cmd_seq = cmd_seq ^ 0x5A5A0000
        elif mode == "wrong_session":
            session = session ^ 0x00010001
        m.ack_counter = (m.ack_counter + 1) & MASK32
        frame = ack_frame(m.ack_counter, session, cmd_seq, ht, m.boot_id, m.mid, status,
                          self.rx_errors, cur)
        if mode == "bad_crc":
            frame = frame[:-1] + bytes([frame[-1] ^ 0xFF])
        if mode == "normal":
            m.last_ack = frame
        info = {"ev": "ack", "m": m.mid, "cmd_seq": cmd_seq & MASK32, "for_seq": c["seq"],
                "session": session, "host_time_us": ht & MASK32, "status": status,
                "ack_seq": m.ack_counter, "mode": mode}
        t = now + m.ack_delay_s
        outs = [Out(t, frame, sender, info)]
        if mode == "duplicate":
            outs.append(Out(t, frame, sender, {**info, "copy": 2}))
        return outs

    def _run_arms(self, m: Module, c: dict[str, Any], now: float) -> None:
        """A script of knob changes, one step at a time: step i fires after ``after``
        applied commands (``count``: "driving" = without ALL_OFF, the default, or "any")
        counted from the previous step; the command that fires it was answered under
        the old knobs."""
        if not m.arms:
            return
        arm = m.arms[0]
        if c["all_off"] and arm.get("count", "driving") == "driving":
            return
        arm["left"] -= 1
        if arm["left"] > 0:
            return
        m.arms.pop(0)
        self.log(now, "armed_fired", m=m.mid, after_seq=c["seq"],
                 after_host_time_us=c["host_time_us"], set=arm["set"])
        if arm["set"].get("reboot"):
            self.reboot(now, None if arm["set"]["reboot"] == "endpoint" else m.mid)
            return
        self._set_knobs(m, arm["set"])

    def _set_knobs(self, m: Module, knobs: dict[str, Any]) -> None:
        if "silent" in knobs:
            m.silent = bool(knobs["silent"])
        if "refuse" in knobs:
            m.refuse = bool(knobs["refuse"])
        if "ack_mode" in knobs:
            if knobs["ack_mode"] not in ACK_MODES:
                raise ValueError(f"ack_mode {knobs['ack_mode']!r} not in {ACK_MODES}")
            m.ack_mode = knobs["ack_mode"]
        if "ack_delay_s" in knobs:
            m.ack_delay_s = float(knobs["ack_delay_s"])

    def _answer(self, now: float, sender: Any, rejected: bytes, reason: int, module: int,
                detail: int, *, step: int, counted: bool = False) -> list[Out]:
        if not counted:
            self.rx_errors += 1
        self.error_counter = (self.error_counter + 1) & MASK32
        boot = self.modules[module].boot_id if module != 0xFF else self.boot_id
        vmin, vmax = (self.version_min, self.speak) if self.speak > VERSION else (VERSION,
                                                                                 VERSION)
        frame = error_frame(self.error_counter, reason, module, vmin, vmax, boot, detail,
                            rejected)
        info = {"ev": "error", "reason": REASONS[reason], "module": module, "detail": detail,
                "step": step, "echo_version": rejected[1] if len(rejected) > 1 else None,
                "error_seq": self.error_counter}
        return [Out(now, frame, sender, info)]

    # -- version 1 firmware -----------------------------------------------------------
    def _handle_v1(self, frame: bytes, now: float, sender: Any) -> list[Out]:
        """A v1 device: newer-seq v1 COMMANDs of its coil count applied, the rest dropped."""
        n = len(frame)
        if n < 12 or not crc_ok(frame) or frame[0] != MAGIC or frame[1] != 1:
            self.rx_errors += 1
            self.log(now, "v1_drop", n=n, version=frame[1] if n > 1 else None)
            return []
        k_total = sum(self.coils)
        if frame[2] != T_COMMAND or n < 18 or n != 18 + 2 * struct.unpack_from("<H", frame, 12)[0]:
            self.rx_errors += 1
            return []
        k = struct.unpack_from("<H", frame, 12)[0]
        if k != k_total:
            self.rx_errors += 1
            self.log(now, "v1_drop", n=n, k=k)
            return []
        seq, ht = struct.unpack_from("<II", frame, 4)
        if self.v1_applied_once and not newer(seq, self.v1_last_seq):
            self.log(now, "v1_stale", seq=seq)
            return []
        self.v1_applied_once, self.v1_last_seq = True, seq
        codes = list(struct.unpack_from(f"<{k}H", frame, 14))
        if frame[3] & FLAG_ALL_OFF:
            codes = [0] * k
        self.log(now, "v1_apply", seq=seq, all_off=bool(frame[3] & FLAG_ALL_OFF), codes=codes)
        self.v1_ack_counter += 1
        cur = [int(round(q / 65535 * I_MAX_MA)) for q in codes]
        status = ST_OUTPUTS_OFF if not any(codes) else 0
        ack = v1_ack_frame(self.v1_ack_counter, seq, ht, status | ST_CURRENTS_VALID,
                           self.rx_errors, cur)
        return [Out(now, ack, sender, {"ev": "v1_ack", "cmd_seq": seq})]

    # -- control ----------------------------------------------------------------------
    def control(self, req: dict[str, Any], now: float) -> dict[str, Any]:
        """Apply one control request; return the answer.

        ``{"op": "set", "module": m | null (all), "silent": b, "ack_mode": s,
        "ack_delay_s": x}``; ``{"op": "arm", "module": m, "after": N, "set": {...}}``
        (after the module's next N applied driving commands; ``"set": {"reboot":
        "endpoint"|"module"}`` reboots); ``{"op": "speak", "version": v}``;
        ``{"op": "reboot", "module": m | null}``; ``{"op": "state"}``;
        ``{"op": "mark", ...}`` (written to the log).
        """
        op = req.get("op")
        if op == "set":
            mods = self.modules if req.get("module") is None else [self.modules[req["module"]]]
            for m in mods:
                self._set_knobs(m, req)
            self.log(now, "control", **req)
        elif op == "arm":
            self.modules[req["module"]].arms.append({"left": int(req["after"]),
                                                     "count": req.get("count", "driving"),
                                                     "set": dict(req["set"])})
            self.log(now, "control", **req)
        elif op == "speak":
            self.speak = int(req["version"])
            self.version_min = int(req.get("version_min", self.speak))
            self.log(now, "control", **req)
        elif op == "reboot":
            self.reboot(now, req.get("module"))
        elif op == "mark":
            self.log(now, "mark", **{k: v for k, v in req.items() if k != "op"})
        elif op != "state":
            return {"ok": False, "error": f"unknown op {op!r}"}
        return {"ok": True, "t": now, "boot_id": self.boot_id, "speak": self.speak,
                "rx_errors": self.rx_errors, "errors_sent": self.error_counter,
                "modules": [{"id": m.mid, "k": m.k, "boot_id": m.boot_id, "session": m.session,
                             "last_seq": m.last_seq, "codes": m.codes, "on": m.on,
                             "applied": m.applied, "stale": m.commands_stale,
                             "gaps": m.command_seq_gaps, "silent": m.silent,
                             "ack_mode": m.ack_mode, "ack_delay_s": m.ack_delay_s}
                            for m in self.modules]}


# --- transports -------------------------------------------------------------------------
class SerialLink:
    """The device's end of a pty pair: COBS frames, each followed by one 0x00 (§11)."""

    def __init__(self) -> None:
        from cobs import cobs  # the framing library the specification names

        self._cobs = cobs
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # the PC's pyserial sets raw too; no echo before it opens
        self.path = os.ttyname(self.slave)  # the slave stays open: no hang-up between runs
        os.set_blocking(self.master, False)
        self.buf = bytearray()
        self.oversize = 0

    def fileno(self) -> int:
        return self.master

    def receive(self) -> list[bytes | None]:
        """Decoded frames (``None`` for a packet that is not valid COBS or too long)."""
        try:
            self.buf += os.read(self.master, 65536)
        except (BlockingIOError, OSError):
            return []
        out: list[bytes | None] = []
        while True:
            i = self.buf.find(0)
            if i < 0:
                if len(self.buf) > MAX_COBS_PACKET:  # no delimiter in sight: drop the junk
                    self.buf.clear()
                    self.oversize += 1
                    out.append(None)
                break
            pkt = bytes(self.buf[:i])
            del self.buf[: i + 1]
            if not pkt:  # an empty packet (two delimiters): nothing was sent
                continue
            if len(pkt) > MAX_COBS_PACKET:
                out.append(None)
                continue
            try:
                out.append(self._cobs.decode(pkt))
            except self._cobs.DecodeError:
                out.append(None)
        return out

    def send(self, frame: bytes, dest: Any) -> None:
        data = self._cobs.encode(frame) + b"\0"
        while data:
            try:
                n = os.write(self.master, data)
                data = data[n:]
            except BlockingIOError:
                select.select([], [self.master], [], 0.01)


class UdpLink:
    """One frame per datagram; answers go to the datagram's source (§11)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self) -> list[tuple[bytes, Any]]:
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # ICMP port unreachable from a PC that has gone
                continue
            out.append((data, addr))

    def send(self, frame: bytes, dest: Any) -> None:
        try:
            self.sock.sendto(frame, dest)
        except OSError:
            pass


def serve(args: argparse.Namespace) -> int:
    coils = ([int(x) for x in args.coils.split(",")] if args.coils else
             [args.coils_per_module] * args.modules)
    log = open(args.json_log, "a", buffering=1) if args.json_log else None  # noqa: SIM115
    ep = Endpoint(coils, log=log, boot_id=args.boot_id,
                  measures_current=not args.no_currents)
    if args.speak != VERSION:
        ep.speak = args.speak
        ep.version_min = args.speak if args.speak_min is None else args.speak_min
    link: UdpLink | SerialLink = SerialLink() if args.serial else UdpLink(args.udp)
    ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctl.bind(("127.0.0.1", args.control_port))
    ctl.setblocking(False)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    hello = {"udp": getattr(link, "port", None), "serial": getattr(link, "path", None),
             "control": ctl.getsockname()[1], "boot_id": ep.boot_id, "coils": coils,
             "pid": os.getpid()}
    ep.log(time.monotonic(), "start", **hello)
    print(json.dumps(hello), flush=True)
    pending: list[Out] = []

    def emit(outs: list[Out]) -> None:
        for o in outs:
            heapq.heappush(pending, o)

    while not stop:
        now = time.monotonic()
        deadlines = [d for d in (ep.next_deadline(), pending[0].t_send if pending else None)
                     if d is not None]
        timeout = max(0.0, min(deadlines) - now) if deadlines else 0.5
        try:
            ready, _, _ = select.select([link, ctl], [], [], min(timeout, 0.5))
        except InterruptedError:
            continue
        now = time.monotonic()
        ep.tick(now)
        if link in ready:
            if isinstance(link, SerialLink):
                for frame in link.receive():
                    if frame is None:  # undecodable or over-long packet: line noise
                        ep.rx_errors += 1
                        ep.log(now, "reject", step=1, cobs=True)
                        continue
                    emit(ep.handle(frame, now, None))
            else:
                for frame, addr in link.receive():
                    emit(ep.handle(frame, now, addr))
        if ctl in ready:
            while True:
                try:
                    data, addr = ctl.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
                try:
                    ans = ep.control(json.loads(data), now)
                except Exception as exc:  # noqa: BLE001 - answer the test, keep running
                    ans = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                ctl.sendto(json.dumps(ans).encode(), addr)
        now = time.monotonic()
        while pending and pending[0].t_send <= now:
            o = heapq.heappop(pending)
            link.send(o.frame, o.dest)
            info = dict(o.info)
            ep.log(time.monotonic(), info.pop("ev"), **info)  # logged at its send time
    ep.log(time.monotonic(), "exit")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--udp", type=int, metavar="PORT", help="UDP port on 127.0.0.1 (0: any)")
    g.add_argument("--serial", action="store_true", help="a pty pair; prints the slave path")
    p.add_argument("--modules", type=int, default=1)
    p.add_argument("--coils-per-module", type=int, default=16)
    p.add_argument("--coils", help="comma-separated coil count per module (overrides)")
    p.add_argument("--json-log", metavar="FILE")
    p.add_argument("--control-port", type=int, default=0)
    p.add_argument("--boot-id", type=lambda s: int(s, 0), default=None)
    p.add_argument("--speak", type=int, default=VERSION, help="protocol version spoken")
    p.add_argument("--speak-min", type=int, default=None,
                   help="lowest version a future firmware accepts (default: --speak)")
    p.add_argument("--no-currents", action="store_true")
    return serve(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
