"""The wire protocol between the PC and the coil modules (and the twin's camera).

One binary format, specified in ``docs/protocol.md`` (byte layouts, examples):
every message is a *frame* -- an 8-byte header (magic, version, type, flags,
sequence number), a type-specific payload, and a CRC-32 trailer over all bytes
before it.  All integers and floats are little-endian (the byte order of the
modules' ARM cores).  The CRC is zlib's CRC-32 (ISO-HDLC / IEEE 802.3,
polynomial 0x04C11DB7, reflected, init and final XOR 0xFFFFFFFF).

Message types:

* ``COMMAND`` (PC -> device): per-coil activations quantised to 16 bits
  (q = round(u * 65535)), the host's send time for round-trip measurement.
* ``ACK`` (device -> PC): which command was applied, status flags, rejected
  frame count and the measured coil currents where the device has them.
* ``POSITIONS`` (camera -> PC): one frame's ball centres in metres with the
  camera's own capture and send times.
* ``IMAGE`` (camera -> PC): one raw frame (8-bit, row-major) with the same times.

Transports: a UDP datagram carries exactly one frame; a serial line carries
frames COBS-encoded and terminated by a zero byte (:func:`cobs_encode_frame`,
:class:`CobsStream`); a TCP stream carries each frame behind a 32-bit length
(:func:`length_prefixed`).

Decoding never raises anything but :class:`ProtocolError` (a ValueError),
whatever the input bytes.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np
from cobs import cobs

MAGIC = 0x4D
"""First byte of every frame ('M')."""
VERSION = 1
"""Protocol version this module speaks."""

COMMAND, ACK, POSITIONS, IMAGE = 0x01, 0x02, 0x03, 0x04
"""Message types."""
TYPE_NAMES = {COMMAND: "COMMAND", ACK: "ACK", POSITIONS: "POSITIONS", IMAGE: "IMAGE"}

FLAG_ALL_OFF = 0x01
"""COMMAND flag: switch every coil off (the activations are ignored)."""

STATUS_OUTPUTS_OFF = 0x01
"""ACK status bit: the coils are off now (ALL_OFF command or watchdog)."""
STATUS_WATCHDOG_TRIPPED = 0x02
"""ACK status bit: the watchdog switched the coils off since the previous ACK."""
STATUS_CURRENTS_VALID = 0x04
"""ACK status bit: the current fields hold measurements."""

CURRENT_UNKNOWN = -32768
"""i16 value of a current the device does not measure."""

WATCHDOG_S = 0.050
"""Device watchdog: all coils off when no valid command arrived for this long [s]."""

Q_MAX = 65535
"""Full-scale activation code."""

MAX_COILS = 1024
MAX_BALLS = 255
MAX_IMAGE_BYTES = 64 * 1024 * 1024

_HEADER = struct.Struct("<BBBBI")  # magic, version, type, flags, seq
_CRC = struct.Struct("<I")
_CMD = struct.Struct("<IH")  # host_time_us, n_coils
_ACK = struct.Struct("<IIBBHH")  # cmd_seq, echo_host_time_us, status, reserved, rx_errors, n
_POS = struct.Struct("<QQB3x")  # capture_us, send_us, n_balls
_IMG = struct.Struct("<QQHHBB2x")  # capture_us, send_us, width, height, channels, encoding
_LEN = struct.Struct("<I")

HEADER_SIZE = _HEADER.size
CRC_SIZE = _CRC.size


class ProtocolError(ValueError):
    """A frame that is not valid (bad CRC, length, magic, version, type or field)."""


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC of ``data`` (zlib's; check value 0xCBF43926 for b"123456789")."""
    return zlib.crc32(data) & 0xFFFFFFFF


def quantise(activations: np.ndarray) -> np.ndarray:
    """Activations -> uint16 codes: NaN -> 0, clipped to [0, 1], round(u * 65535)."""
    u = np.asarray(activations, dtype=float).ravel()
    u = np.where(np.isfinite(u), u, 0.0)
    return np.rint(np.clip(u, 0.0, 1.0) * Q_MAX).astype("<u2")


def dequantise(codes: np.ndarray) -> np.ndarray:
    """uint16 codes -> activations in [0, 1]."""
    return np.asarray(codes, dtype=float) / Q_MAX


def seq_newer(a: int, b: int) -> bool:
    """True when sequence number ``a`` is newer than ``b`` (RFC 1982 serial arithmetic, 32 bit)."""
    d = (a - b) & 0xFFFFFFFF
    return 0 < d < 0x80000000


def seq_gap(new: int, last: int) -> int:
    """Sequence numbers skipped between ``last`` and a newer ``new`` (0 when consecutive)."""
    return ((new - last) & 0xFFFFFFFF) - 1


@dataclass(frozen=True, eq=False)
class CommandMsg:
    """COMMAND: activations for every coil of the device.

    Attributes
    ----------
    seq : int
        Sequence number (u32, +1 per command, wraps).
    codes : ndarray of uint16, shape (K,)
        Quantised activations (u = code / 65535; current reference u * i_max).
    host_time_us : int
        The host's send time [us] mod 2^32 (echoed in the ACK for round trips).
    all_off : bool
        Switch every coil off (codes ignored).
    """

    seq: int
    codes: np.ndarray
    host_time_us: int = 0
    all_off: bool = False

    @property
    def activations(self) -> np.ndarray:
        """The commanded activations in [0, 1] (zeros when ``all_off``)."""
        return np.zeros(len(self.codes)) if self.all_off else dequantise(self.codes)


@dataclass(frozen=True, eq=False)
class AckMsg:
    """ACK: the device applied a command.

    Attributes
    ----------
    seq : int
        The device's own ACK counter.
    cmd_seq : int
        Sequence number of the command now applied.
    host_time_us : int
        That command's ``host_time_us``, echoed.
    status : int
        ``STATUS_*`` bits.
    rx_errors : int
        Frames the device rejected so far (mod 2^16).
    currents_a : ndarray, shape (K,)
        Measured coil currents [A] (NaN where not measured).
    """

    seq: int
    cmd_seq: int
    host_time_us: int = 0
    status: int = 0
    rx_errors: int = 0
    currents_a: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, eq=False)
class PositionsMsg:
    """POSITIONS: ball centres of one camera frame.

    Attributes
    ----------
    seq : int
        Frame counter of the camera.
    capture_us : int
        Mid-exposure time [us] on the camera's clock (u64, arbitrary epoch).
    send_us : int
        When the camera sent it [us], same clock.
    positions_m : ndarray, shape (B, 2)
        Platform x, y [m] (float32 on the wire; NaN: not found).
    """

    seq: int
    capture_us: int
    send_us: int
    positions_m: np.ndarray


@dataclass(frozen=True, eq=False)
class ImageMsg:
    """IMAGE: one raw camera frame (encoding 0: 8-bit samples, row-major, channels last).

    Attributes
    ----------
    seq, capture_us, send_us
        As in :class:`PositionsMsg`.
    image : ndarray of uint8, shape (H, W, C) or (H, W)
    """

    seq: int
    capture_us: int
    send_us: int
    image: np.ndarray


Message = CommandMsg | AckMsg | PositionsMsg | ImageMsg


def _frame(mtype: int, flags: int, seq: int, payload: bytes) -> bytes:
    body = _HEADER.pack(MAGIC, VERSION, mtype, flags, seq & 0xFFFFFFFF) + payload
    return body + _CRC.pack(crc32(body))


def encode_command(seq: int, activations: np.ndarray, host_time_us: int = 0,
                   all_off: bool = False) -> bytes:
    """One COMMAND frame; activations are sanitised by :func:`quantise`."""
    q = quantise(activations)
    if q.size > MAX_COILS:
        raise ProtocolError(f"at most {MAX_COILS} coils per command, got {q.size}")
    payload = _CMD.pack(host_time_us & 0xFFFFFFFF, q.size) + q.tobytes()
    return _frame(COMMAND, FLAG_ALL_OFF if all_off else 0, seq, payload)


def encode_ack(seq: int, cmd_seq: int, host_time_us: int = 0, status: int = 0,
               rx_errors: int = 0, currents_a: np.ndarray | None = None) -> bytes:
    """One ACK frame; currents in A are sent as i16 milliamperes (NaN -> unknown)."""
    c = np.zeros(0) if currents_a is None else np.asarray(currents_a, dtype=float).ravel()
    ma = np.where(np.isfinite(c), np.clip(np.rint(c * 1000.0), -32767, 32767),
                  CURRENT_UNKNOWN).astype("<i2")
    payload = _ACK.pack(cmd_seq & 0xFFFFFFFF, host_time_us & 0xFFFFFFFF, status & 0xFF, 0,
                        rx_errors & 0xFFFF, ma.size) + ma.tobytes()
    return _frame(ACK, 0, seq, payload)


def encode_positions(seq: int, capture_us: int, send_us: int, positions_m: np.ndarray) -> bytes:
    """One POSITIONS frame (float32 metres)."""
    p = np.asarray(positions_m, dtype="<f4").reshape(-1, 2)
    if p.shape[0] > MAX_BALLS:
        raise ProtocolError(f"at most {MAX_BALLS} balls per frame, got {p.shape[0]}")
    payload = _POS.pack(capture_us, send_us, p.shape[0]) + p.tobytes()
    return _frame(POSITIONS, 0, seq, payload)


def encode_image(seq: int, capture_us: int, send_us: int, image: np.ndarray) -> bytes:
    """One IMAGE frame of an 8-bit (H, W) or (H, W, C) image."""
    a = np.ascontiguousarray(image, dtype=np.uint8)
    if a.ndim == 2:
        h, w, c = a.shape[0], a.shape[1], 1
    elif a.ndim == 3:
        h, w, c = a.shape
    else:
        raise ProtocolError(f"image must be (H, W) or (H, W, C), got shape {a.shape}")
    payload = _IMG.pack(capture_us, send_us, w, h, c, 0) + a.tobytes()
    return _frame(IMAGE, 0, seq, payload)


def decode(frame: bytes | bytearray | memoryview) -> Message:
    """Parse and check one frame; raises :class:`ProtocolError` on anything invalid."""
    b = memoryview(frame).cast("B") if not isinstance(frame, bytes) else frame
    n = len(b)
    if n < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError(f"frame of {n} bytes is shorter than header + CRC")
    (crc_rx,) = _CRC.unpack_from(b, n - CRC_SIZE)
    if crc32(b[: n - CRC_SIZE]) != crc_rx:
        raise ProtocolError("CRC mismatch")
    magic, version, mtype, flags, seq = _HEADER.unpack_from(b, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic 0x{magic:02x}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version} (this end speaks {VERSION})")
    body = b[HEADER_SIZE: n - CRC_SIZE]
    m = len(body)
    if mtype == COMMAND:
        if m < _CMD.size:
            raise ProtocolError("COMMAND payload too short")
        t_us, k = _CMD.unpack_from(body, 0)
        if m != _CMD.size + 2 * k:
            raise ProtocolError(f"COMMAND for {k} coils has {m} payload bytes")
        codes = np.frombuffer(body, dtype="<u2", count=k, offset=_CMD.size).copy()
        return CommandMsg(seq, codes, t_us, bool(flags & FLAG_ALL_OFF))
    if mtype == ACK:
        if m < _ACK.size:
            raise ProtocolError("ACK payload too short")
        cseq, t_us, status, _, rx_err, k = _ACK.unpack_from(body, 0)
        if m != _ACK.size + 2 * k:
            raise ProtocolError(f"ACK with {k} currents has {m} payload bytes")
        ma = np.frombuffer(body, dtype="<i2", count=k, offset=_ACK.size)
        cur = np.where(ma == CURRENT_UNKNOWN, np.nan, ma / 1000.0)
        return AckMsg(seq, cseq, t_us, status, rx_err, cur)
    if mtype == POSITIONS:
        if m < _POS.size:
            raise ProtocolError("POSITIONS payload too short")
        cap, snd, k = _POS.unpack_from(body, 0)
        if m != _POS.size + 8 * k:
            raise ProtocolError(f"POSITIONS for {k} balls has {m} payload bytes")
        p = np.frombuffer(body, dtype="<f4", count=2 * k, offset=_POS.size)
        return PositionsMsg(seq, cap, snd, p.astype(float).reshape(k, 2))
    if mtype == IMAGE:
        if m < _IMG.size:
            raise ProtocolError("IMAGE payload too short")
        cap, snd, w, h, c, enc = _IMG.unpack_from(body, 0)
        if enc != 0:
            raise ProtocolError(f"IMAGE encoding {enc} unknown")
        if w * h * c != m - _IMG.size or w == 0 or h == 0 or c == 0:
            raise ProtocolError(f"IMAGE {w}x{h}x{c} has {m - _IMG.size} pixel bytes")
        img = np.frombuffer(body, dtype=np.uint8, offset=_IMG.size).reshape(h, w, c)
        return ImageMsg(seq, cap, snd, img[:, :, 0] if c == 1 else img)
    raise ProtocolError(f"unknown message type 0x{mtype:02x}")


# -- transports ---------------------------------------------------------------------------

def cobs_encode_frame(frame: bytes) -> bytes:
    """A frame as sent on a serial line: COBS-encoded, then one 0x00 delimiter."""
    return cobs.encode(frame) + b"\x00"


class CobsStream:
    """Splits a serial byte stream into frames (COBS, 0x00-delimited).

    Bytes are fed as they arrive; :meth:`feed` returns the complete, decoded
    frames (still unchecked: pass them to :func:`decode`).  A packet that is
    not valid COBS or longer than ``max_frame`` is dropped and counted in
    ``errors``; the stream resynchronises at the next zero byte.
    """

    def __init__(self, max_frame: int = 4096) -> None:
        self.max_frame = int(max_frame)
        self._buf = bytearray()
        self._overflow = False
        self.errors = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Frames completed by ``data`` (possibly none)."""
        out = []
        start = 0
        while True:
            z = data.find(b"\x00", start)
            if z < 0:
                self._append(data[start:])
                return out
            self._append(data[start:z])
            if self._overflow:
                self.errors += 1
            elif self._buf:
                try:
                    out.append(cobs.decode(bytes(self._buf)))
                except cobs.DecodeError:
                    self.errors += 1
            self._buf.clear()
            self._overflow = False
            start = z + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflow:
            return
        self._buf += chunk
        if len(self._buf) > self.max_frame + self.max_frame // 254 + 2:
            self._overflow = True
            self._buf.clear()


def length_prefixed(frame: bytes) -> bytes:
    """A frame as sent on a TCP stream: u32 little-endian length, then the frame."""
    return _LEN.pack(len(frame)) + frame


def read_length_prefixed(recv_exact, max_len: int = MAX_IMAGE_BYTES + 64) -> bytes:
    """Read one length-prefixed frame with ``recv_exact(n) -> bytes``; ProtocolError if too long."""
    (n,) = _LEN.unpack(recv_exact(_LEN.size))
    if n > max_len or n < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError(f"stream frame length {n} out of range")
    return recv_exact(n)


def us(t_s: float) -> int:
    """Seconds -> integer microseconds (for the u64/u32 time fields)."""
    return int(math.floor(t_s * 1e6 + 0.5))


# -- the device side ----------------------------------------------------------------------

class DeviceEndpoint:
    """The device side of the protocol as a pure state machine (time passed in, no I/O).

    This is what module firmware implements and what the twin runs: it accepts
    valid COMMAND frames for its number of coils, drops stale and duplicated
    ones (sequence number not newer than the last applied), counts skipped
    sequence numbers, answers every applied command with an ACK, and switches
    every coil off when no valid command has arrived for :data:`WATCHDOG_S`.

    Parameters
    ----------
    n_coils : int
        Coils this device drives (a COMMAND for another number is rejected).
    i_max_a : float
        Current at activation 1 [A] (the currents the ACK reports are u * i_max).
    watchdog_s : float
        Silence after which the coils go off [s].
    """

    def __init__(self, n_coils: int, i_max_a: float = 0.42, watchdog_s: float = WATCHDOG_S) -> None:
        self.n_coils = int(n_coils)
        self.i_max_a = float(i_max_a)
        self.watchdog_s = float(watchdog_s)
        self.activations = np.zeros(self.n_coils)
        self.outputs_on = False
        self.last_seq: int | None = None
        self.last_host_time_us = 0
        self.last_valid_s = -math.inf
        self.last_all_off = False
        self.commands_received = 0
        self.command_seq_gaps = 0
        self.commands_stale = 0
        self.rx_errors = 0
        self.watchdog_trips = 0
        self.all_off_commands = 0
        self.max_silence_to_all_off_s = 0.0
        self.first_command_s: float | None = None
        self._ack_seq = 0
        self._tripped_since_ack = False

    def receive(self, frame: bytes, now_s: float) -> bytes | None:
        """Handle one received frame at ``now_s``; returns the ACK to send, if any."""
        try:
            msg = decode(frame)
        except ProtocolError:
            self.rx_errors += 1
            return None
        if not isinstance(msg, CommandMsg) or len(msg.codes) != self.n_coils:
            self.rx_errors += 1
            return None
        if self.last_seq is not None:
            if not seq_newer(msg.seq, self.last_seq):
                self.commands_stale += 1
                return None
            self.command_seq_gaps += seq_gap(msg.seq, self.last_seq)
        if self.first_command_s is None:
            self.first_command_s = now_s
        self.last_seq = msg.seq
        self.last_host_time_us = msg.host_time_us
        self.commands_received += 1
        self.last_all_off = msg.all_off
        if msg.all_off:
            self.all_off_commands += 1
            self._switch_off(now_s, now_s)
        else:
            self.activations = msg.activations
            self.outputs_on = bool(np.any(msg.codes))
        self.last_valid_s = now_s
        return self.ack()

    def check_watchdog(self, now_s: float) -> bool:
        """Switch off if the silence reached the watchdog time; True when it tripped now."""
        if self.outputs_on and now_s - self.last_valid_s >= self.watchdog_s:
            self.watchdog_trips += 1
            self._tripped_since_ack = True
            self._switch_off(self.last_valid_s, now_s)
            return True
        return False

    @property
    def watchdog_deadline_s(self) -> float:
        """When the watchdog trips if nothing arrives (inf while the coils are off)."""
        return self.last_valid_s + self.watchdog_s if self.outputs_on else math.inf

    def _switch_off(self, last_valid_s: float, now_s: float) -> None:
        self.activations = np.zeros(self.n_coils)
        self.outputs_on = False
        if math.isfinite(last_valid_s):
            self.max_silence_to_all_off_s = max(self.max_silence_to_all_off_s,
                                                now_s - last_valid_s)

    def currents_a(self) -> np.ndarray:
        """Coil currents [A] (the current loop is taken as ideal: u * i_max)."""
        return self.activations * self.i_max_a

    def ack(self) -> bytes:
        """An ACK frame for the last applied command."""
        status = STATUS_CURRENTS_VALID | (0 if self.outputs_on else STATUS_OUTPUTS_OFF)
        if self._tripped_since_ack:
            status |= STATUS_WATCHDOG_TRIPPED
            self._tripped_since_ack = False
        self._ack_seq = (self._ack_seq + 1) & 0xFFFFFFFF
        return encode_ack(self._ack_seq, self.last_seq or 0, self.last_host_time_us, status,
                          self.rx_errors, self.currents_a())

    def counters(self) -> dict[str, float | int]:
        """The figures the twin reports on exit."""
        return {"commands_received": self.commands_received,
                "command_seq_gaps": self.command_seq_gaps,
                "commands_stale": self.commands_stale,
                "frames_rejected": self.rx_errors,
                "all_off_commands": self.all_off_commands,
                "watchdog_trips": self.watchdog_trips,
                "max_command_silence_to_all_off_s": self.max_silence_to_all_off_s}
