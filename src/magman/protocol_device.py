"""The device side of the coil link (:mod:`magman.protocol` version 2): a coil module.

:class:`DeviceEndpoint` is what a coil module does with the frames it receives:
decode and check them, hold the commanded activations, answer with ACK or ERROR,
and switch its coils off when the watchdog (:data:`magman.protocol.WATCHDOG_S`)
expires.  The twin (:mod:`magman.twin`) runs it behind its socket; the tests use it
as the device a driver talks to.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from magman.protocol import (
    COMMAND,
    CRC_SIZE,
    ERR_BAD_COIL_COUNT,
    ERR_BAD_FIELD,
    ERR_BAD_LENGTH,
    ERR_BAD_MODULE,
    ERR_BAD_TYPE,
    ERR_BAD_VERSION,
    ERR_SESSION_BUSY,
    ERROR,
    FLAG_ALL_OFF,
    MAGIC,
    MAX_COILS,
    MAX_DEVICE_FRAME,
    MAX_MODULES,
    MIN_FRAME,
    MODULE_ENDPOINT,
    SESSION_IDLE_S,
    STATUS_CURRENTS_VALID,
    STATUS_NEW_SESSION,
    STATUS_OUTPUTS_OFF,
    STATUS_WATCHDOG_TRIPPED,
    VERSION,
    WATCHDOG_S,
    crc32,
    dequantise,
    encode_ack,
    encode_error,
    new_id,
    seq_gap,
    seq_newer,
)


class _Module:
    """One module's state on the device side (docs/protocol.md, sections 5 and 7)."""

    def __init__(self, index: int, n_coils: int) -> None:
        self.index = index
        self.n_coils = n_coils
        self.activations = np.zeros(n_coils)
        self.outputs_on = False
        self.session = 0
        self.last_seq = 0
        self.t_applied = -math.inf
        self.ack_seq = 0
        self.tripped_since_ack = False


class DeviceEndpoint:
    """The device side of the protocol as a pure state machine (time passed in, no I/O).

    This is what module firmware implements and what the twin runs: one endpoint
    serving one or more modules, each with its own coils, session and sequence
    state, watchdog and ACK counter (docs/protocol.md, sections 5-8).  A frame
    is checked in the documented order; a rejected one is answered with an ERROR
    (unless it fails its CRC), an ALL_OFF switches off before any other check,
    a new session replaces an idle one, and a module whose last applied command
    is :data:`WATCHDOG_S` old switches its coils off.

    Parameters
    ----------
    n_coils : int or sequence of int
        Coils of the single module, or of each module (module ids 0, 1, ...).
    i_max_a : float
        Current at activation 1 [A] (the currents the ACK reports are u * i_max).
    watchdog_s : float
        Silence after which a module's coils go off [s].
    boot_id : int, optional
        This power-up's boot id (default: random, non-zero).
    session_idle_s : float
        Silence after which a module's session may be replaced [s].
    """

    def __init__(self, n_coils: int | list[int] | tuple[int, ...], i_max_a: float = 0.42,
                 watchdog_s: float = WATCHDOG_S, boot_id: int | None = None,
                 session_idle_s: float = SESSION_IDLE_S) -> None:
        counts = [int(n_coils)] if np.ndim(n_coils) == 0 else [int(k) for k in n_coils]
        if not counts or len(counts) > MAX_MODULES or not all(1 <= k <= MAX_COILS
                                                              for k in counts):
            raise ValueError(f"a device endpoint serves 1..{MAX_MODULES} modules of "
                             f"1..{MAX_COILS} coils, got {counts}")
        self.modules = [_Module(i, k) for i, k in enumerate(counts)]
        self.n_coils = sum(counts)
        self.i_max_a = float(i_max_a)
        self.watchdog_s = float(watchdog_s)
        self.session_idle_s = float(session_idle_s)
        self.boot_id = new_id() if boot_id is None else int(boot_id) & 0xFFFFFFFF
        self.last_all_off = False
        self.commands_received = self.command_seq_gaps = self.commands_stale = 0
        self.commands_refused = self.rx_errors = self.errors_sent = self.sessions = 0
        self.watchdog_trips = self.all_off_commands = 0
        self.max_silence_to_all_off_s = 0.0
        self.first_command_s: float | None = None
        self._error_seq = 0

    # -- endpoint-wide views ------------------------------------------------------------
    @property
    def activations(self) -> np.ndarray:
        """The held activations of every module's coils, module 0 first."""
        return np.concatenate([m.activations for m in self.modules])

    @property
    def outputs_on(self) -> bool:
        """Some coil of some module is driven."""
        return any(m.outputs_on for m in self.modules)

    @property
    def last_seq(self) -> int | None:
        """Module 0's last applied seq (None before its first session)."""
        m = self.modules[0]
        return m.last_seq if m.session else None

    @property
    def watchdog_deadline_s(self) -> float:
        """When the first watchdog trips if nothing arrives (inf while every coil is off)."""
        return min((m.t_applied + self.watchdog_s for m in self.modules if m.outputs_on),
                   default=math.inf)

    # -- frames -------------------------------------------------------------------------
    def receive(self, frame: bytes, now_s: float) -> bytes | None:
        """Handle one received frame at ``now_s``; the reply (ACK or ERROR) to send, if any."""
        b = bytes(frame)
        n = len(b)
        if n < MIN_FRAME or b[0] != MAGIC or crc32(b[:-CRC_SIZE]) != \
                int.from_bytes(b[n - CRC_SIZE:], "little"):
            self.rx_errors += 1  # noise: nothing in it can be trusted, not even the sender
            return None
        version, mtype, flags = b[1], b[2], b[3]
        if mtype == COMMAND and flags & FLAG_ALL_OFF:  # emergency stop, any version
            if version == VERSION and n >= 20 and b[16] < len(self.modules):
                self._switch_off(self.modules[b[16]], now_s, now_s)
            else:
                for m in self.modules:
                    self._switch_off(m, now_s, now_s)
        if version != VERSION:
            return self._error(ERR_BAD_VERSION, MODULE_ENDPOINT, version, b)
        if mtype == ERROR:
            self.rx_errors += 1
            return None
        if mtype != COMMAND:
            return self._error(ERR_BAD_TYPE, MODULE_ENDPOINT, mtype, b)
        k = b[18] | (b[19] << 8) if n >= 20 else -1  # u16 coil count
        if n > MAX_DEVICE_FRAME or n < 24 or n != 24 + 2 * k:
            return self._error(ERR_BAD_LENGTH, MODULE_ENDPOINT, n, b)
        mid = b[16]
        if mid >= len(self.modules):
            return self._error(ERR_BAD_MODULE, MODULE_ENDPOINT, len(self.modules), b)
        session, t_us = struct.unpack_from("<II", b, 8)
        for bad, off in ((flags & ~FLAG_ALL_OFF, 3), (b[17], 17), (session == 0, 8)):
            if bad:
                return self._error(ERR_BAD_FIELD, mid, off, b)
        mod = self.modules[mid]
        if k != mod.n_coils:
            return self._error(ERR_BAD_COIL_COUNT, mid, mod.n_coils, b)
        seq = int.from_bytes(b[4:8], "little")  # the header's u32 seq (after 4 bytes)
        all_off = bool(flags & FLAG_ALL_OFF)
        new = False
        if mod.session == 0 or (session != mod.session
                                and now_s - mod.t_applied >= self.session_idle_s):
            mod.session, mod.last_seq, new = session, seq, True
            self.sessions += 1
        elif session != mod.session:
            self.commands_refused += 1
            return self._error(ERR_SESSION_BUSY, mid, mod.session, b)
        elif all_off:
            if seq_newer(seq, mod.last_seq):
                mod.last_seq = seq
        elif seq_newer(seq, mod.last_seq):
            self.command_seq_gaps += seq_gap(seq, mod.last_seq)
            mod.last_seq = seq
        else:
            self.commands_stale += 1
            return None
        codes = np.frombuffer(b, dtype="<u2", count=k, offset=20)
        return self._apply(mod, seq, session, t_us, codes, all_off, new, now_s)

    def _apply(self, mod: _Module, seq: int, session: int, t_us: int, codes: np.ndarray,
               all_off: bool, new: bool, now_s: float) -> bytes:
        if self.first_command_s is None:
            self.first_command_s = now_s
        self.commands_received += 1
        self.last_all_off = all_off
        if all_off:
            self.all_off_commands += 1
            self._switch_off(mod, now_s, now_s)
        else:
            mod.activations = dequantise(codes)
            mod.outputs_on = bool(np.any(codes))
        mod.t_applied = now_s
        status = STATUS_CURRENTS_VALID | (0 if mod.outputs_on else STATUS_OUTPUTS_OFF)
        if mod.tripped_since_ack:
            status |= STATUS_WATCHDOG_TRIPPED
            mod.tripped_since_ack = False
        if new:
            status |= STATUS_NEW_SESSION
        mod.ack_seq = (mod.ack_seq + 1) & 0xFFFFFFFF
        return encode_ack(mod.ack_seq, seq, t_us, status, self.rx_errors,
                          mod.activations * self.i_max_a, session, self.boot_id, mod.index)

    def _error(self, reason: int, module: int, detail: int, frame: bytes) -> bytes:
        self.rx_errors += 1
        self.errors_sent += 1
        self._error_seq = (self._error_seq + 1) & 0xFFFFFFFF
        return encode_error(self._error_seq, reason, module, self.boot_id, detail, frame)

    def check_watchdog(self, now_s: float) -> bool:
        """Switch off every module whose silence reached the watchdog time; True if any did."""
        tripped = False
        for m in self.modules:
            if m.outputs_on and now_s - m.t_applied >= self.watchdog_s:
                self.watchdog_trips += 1
                m.tripped_since_ack = True
                self._switch_off(m, m.t_applied, now_s)
                tripped = True
        return tripped

    def _switch_off(self, mod: _Module, last_valid_s: float, now_s: float) -> None:
        if mod.outputs_on and math.isfinite(last_valid_s):
            self.max_silence_to_all_off_s = max(self.max_silence_to_all_off_s,
                                                now_s - last_valid_s)
        mod.activations = np.zeros(mod.n_coils)
        mod.outputs_on = False

    def currents_a(self) -> np.ndarray:
        """Coil currents [A] of every module (the current loop is taken as ideal: u * i_max)."""
        return self.activations * self.i_max_a

    def counters(self) -> dict[str, float | int]:
        """The figures the twin reports on exit."""
        return {"commands_received": self.commands_received,
                "command_seq_gaps": self.command_seq_gaps,
                "commands_stale": self.commands_stale,
                "commands_refused": self.commands_refused,
                "frames_rejected": self.rx_errors,
                "errors_sent": self.errors_sent,
                "sessions": self.sessions,
                "modules": len(self.modules),
                "all_off_commands": self.all_off_commands,
                "watchdog_trips": self.watchdog_trips,
                "max_command_silence_to_all_off_s": self.max_silence_to_all_off_s}
