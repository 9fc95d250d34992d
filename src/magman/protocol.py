"""The wire protocol between the PC and the coil modules (and the twin's camera), version 2.

One binary format, specified in ``docs/protocol.md`` (byte layouts, rules, examples):
every message is a *frame* -- an 8-byte header (magic, version, type, flags,
sequence number), a type-specific payload, and a CRC-32 trailer over all bytes
before it.  All integers and floats are little-endian (the byte order of the
modules' ARM cores).  The CRC is zlib's CRC-32 (ISO-HDLC / IEEE 802.3,
polynomial 0x04C11DB7, reflected, init and final XOR 0xFFFFFFFF).

Message types: ``COMMAND`` (PC -> module), ``ACK`` (module -> PC), ``ERROR``
(endpoint -> PC; its layout is frozen for every version from 2 on), ``POSITIONS``
and ``IMAGE`` (camera -> PC); their fields are the ``*Msg`` classes'.

Version-1 COMMAND and ACK (no session, no module) are kept as
:func:`encode_v1_command` / :func:`decode_v1` for the PC's legacy probe, which
recognises an old device by name instead of by silence.

Transports: a UDP datagram carries exactly one frame; a serial line carries
frames COBS-encoded and terminated by a zero byte (:func:`cobs_encode_frame`,
:class:`CobsStream`); a TCP stream carries each frame behind a 32-bit
little-endian length (:func:`length_prefixed`).

Decoding never raises anything but :class:`ProtocolError` (a ValueError),
whatever the input bytes.
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from dataclasses import dataclass, field

import numpy as np
from cobs import cobs

from magman.deprecation import moved_names

MAGIC = 0x4D
"""First byte of every frame ('M')."""
VERSION = 2
"""Protocol version this module speaks (coil modules and camera)."""
VERSION_MIN = 2
"""Lowest version the device side here accepts (reported in ERROR)."""
LEGACY_VERSION = 1
"""The previous version, recognised by the PC's legacy probe."""
CONTROLLER_LINK_VERSION = 1
"""Version byte of the controller-device link (MEASUREMENT, CONFIG, STEP; separate link)."""

COMMAND, ACK, POSITIONS, IMAGE, ERROR = 0x01, 0x02, 0x03, 0x04, 0x08
"""Message types."""
TYPE_NAMES = {COMMAND: "COMMAND", ACK: "ACK", POSITIONS: "POSITIONS", IMAGE: "IMAGE",
              ERROR: "ERROR"}

FLAG_ALL_OFF = 0x01
"""COMMAND flag: switch every coil of the module off (the activations are ignored)."""

STATUS_OUTPUTS_OFF = 0x01
"""ACK status bit: the module's coils are off after this command."""
STATUS_WATCHDOG_TRIPPED = 0x02
"""ACK status bit: the watchdog switched the coils off since the module's previous ACK."""
STATUS_CURRENTS_VALID = 0x04
"""ACK status bit: the current fields hold measurements."""
STATUS_NEW_SESSION = 0x08
"""ACK status bit: this command started the session on the module."""
_STATUS_RESERVED = 0xF0

ERR_BAD_VERSION, ERR_BAD_TYPE, ERR_BAD_LENGTH, ERR_BAD_MODULE = 1, 2, 3, 4
ERR_BAD_COIL_COUNT, ERR_BAD_FIELD, ERR_SESSION_BUSY = 5, 6, 7
"""ERROR reasons (docs/protocol.md, section 6)."""
REASON_NAMES = {ERR_BAD_VERSION: "BAD_VERSION", ERR_BAD_TYPE: "BAD_TYPE",
                ERR_BAD_LENGTH: "BAD_LENGTH", ERR_BAD_MODULE: "BAD_MODULE",
                ERR_BAD_COIL_COUNT: "BAD_COIL_COUNT", ERR_BAD_FIELD: "BAD_FIELD",
                ERR_SESSION_BUSY: "SESSION_BUSY"}
MODULE_ENDPOINT = 0xFF
"""ERROR module field: the endpoint itself (the frame named no module it could read)."""

CURRENT_UNKNOWN = -32768
"""i16 value of a current the device does not measure."""

WATCHDOG_S = 0.050
"""Device watchdog: a module's coils off when it applied no command for this long [s]."""
SESSION_IDLE_S = 0.050
"""A module's session with no applied command for this long may be replaced [s]."""
ACK_TIMEOUT_S = 0.050
"""PC: a command unanswered for this long makes its module not ok [s]."""
PROBE_INTERVAL_S = 0.1
"""PC: interval of the start-up probe's rounds [s]."""

Q_MAX = 65535
"""Full-scale activation code."""

MAX_COILS = 256
"""Coils per module."""
MAX_MODULES = 255
"""Modules per endpoint (ids 0..254)."""
MAX_DEVICE_FRAME = 548
"""Largest COMMAND/ACK/ERROR [bytes]: fits a 576-byte IPv4 datagram unfragmented."""
MAX_BALLS = 255
MAX_IMAGE_BYTES = 64 * 1024 * 1024

_HEADER = struct.Struct("<BBBBI")  # magic, version, type, flags, seq
_CRC = struct.Struct("<I")
_CMD = struct.Struct("<IIBBH")  # session, host_time_us, module, reserved, n_coils
_ACK = struct.Struct("<IIIIBBHH")  # session, cmd_seq, host_time_us, boot_id, module,
#                                    status, rx_errors, n_currents
_ERR = struct.Struct("<BBBBII16s")  # reason, module, vmin, vmax, boot_id, detail, echo
_V1_CMD = struct.Struct("<IH")  # host_time_us, n_coils
_V1_ACK = struct.Struct("<IIBBHH")  # cmd_seq, host_time_us, status, reserved, rx_errors, n
_POS = struct.Struct("<QQB3s")  # capture_us, send_us, n_balls, reserved
_IMG = struct.Struct("<QQHHBB2s")  # capture_us, send_us, width, height, channels, encoding
_LEN = struct.Struct("<I")

HEADER_SIZE = _HEADER.size
CRC_SIZE = _CRC.size
ERROR_SIZE = HEADER_SIZE + _ERR.size + CRC_SIZE
MIN_FRAME = HEADER_SIZE + CRC_SIZE


class ProtocolError(ValueError):
    """A frame that is not valid (bad CRC, length, magic, version, type or field).

    Attributes
    ----------
    version : int or None
        The frame's version byte when that was the reason (another version).
    """

    def __init__(self, message: str, version: int | None = None) -> None:
        super().__init__(message)
        self.version = version


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC of ``data`` (zlib's; check value 0xCBF43926 for b"123456789")."""
    return zlib.crc32(data) & 0xFFFFFFFF


def quantise(activations: np.ndarray) -> np.ndarray:
    """Activations -> uint16 codes: NaN/inf -> 0, clipped to [0, 1], round(u * 65535)."""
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


def new_id() -> int:
    """A random non-zero u32 (session ids, boot ids)."""
    while True:
        v = int.from_bytes(os.urandom(4), "little")
        if v:
            return v


@dataclass(frozen=True, eq=False)
class CommandMsg:
    """COMMAND: activations for every coil of one module.

    Attributes
    ----------
    seq : int
        The PC's command number in the session (u32, +1 per tick, wraps).
    codes : ndarray of uint16, shape (K,)
        Quantised activations of the module's coils (u = code / 65535).
    host_time_us : int
        The host's send time [us] mod 2^32 (echoed in the ACK).
    all_off : bool
        Switch every coil of the module off (codes ignored).
    session : int
        The PC's session id (non-zero).
    """

    seq: int
    codes: np.ndarray
    host_time_us: int = 0
    all_off: bool = False
    session: int = 1
    module: int = 0

    @property
    def activations(self) -> np.ndarray:
        """The commanded activations in [0, 1] (zeros when ``all_off``)."""
        return np.zeros(len(self.codes)) if self.all_off else dequantise(self.codes)


@dataclass(frozen=True, eq=False)
class AckMsg:
    """ACK: a module applied a command.

    Attributes
    ----------
    seq : int
        The module's ACK counter (1 for its first ACK after power-up).
    cmd_seq : int
        Sequence number of the command answered.
    host_time_us : int
        That command's ``host_time_us``, echoed.
    status : int
        ``STATUS_*`` bits.
    rx_errors : int
        Frames the endpoint rejected so far (mod 2^16).
    currents_a : ndarray, shape (K,)
        Measured coil currents [A] (NaN where not measured).
    session : int
        That command's session, echoed.
    boot_id : int
        The module's boot id (changes at every reset).
    """

    seq: int
    cmd_seq: int
    host_time_us: int = 0
    status: int = 0
    rx_errors: int = 0
    currents_a: np.ndarray = field(default_factory=lambda: np.zeros(0))
    session: int = 1
    boot_id: int = 1
    module: int = 0


@dataclass(frozen=True, eq=False)
class ErrorMsg:
    """ERROR: an endpoint rejected a frame.

    Attributes
    ----------
    seq : int
        The endpoint's ERROR counter.
    reason : int
        ``ERR_*``.
    module : int
        The rejecting module (:data:`MODULE_ENDPOINT`: the endpoint).
    version_min, version_max : int
        The protocol versions the endpoint accepts.
    boot_id : int
        Boot id of that module (or of the endpoint).
    detail : int
        Per reason (the version received, the module's coil count, ...).
    echo : bytes
        The first 16 bytes of the rejected frame (zero-padded).
    version : int
        The ERROR frame's own version byte (the sender's version).
    """

    seq: int
    reason: int
    module: int
    version_min: int
    version_max: int
    boot_id: int
    detail: int
    echo: bytes
    version: int = VERSION

    @property
    def reason_name(self) -> str:
        """The reason's name (``BAD_VERSION``, ...)."""
        return REASON_NAMES.get(self.reason, f"reason {self.reason}")

    @property
    def echo_version(self) -> int:
        """Version byte of the rejected frame."""
        return self.echo[1]

    @property
    def echo_session(self) -> int:
        """Bytes 8..11 of the rejected frame: its session if it was a version-2 COMMAND."""
        return int.from_bytes(self.echo[8:12], "little")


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


@dataclass(frozen=True, eq=False)
class V1AckMsg:
    """A version-1 ACK (what an old device answers to the legacy probe)."""

    seq: int
    cmd_seq: int
    host_time_us: int
    status: int
    n_currents: int


Message = CommandMsg | AckMsg | ErrorMsg | PositionsMsg | ImageMsg


def encode_frame(mtype: int, flags: int, seq: int, payload: bytes,
           version: int = CONTROLLER_LINK_VERSION) -> bytes:
    """A frame with a CRC; the default version byte is the controller-device link's."""
    body = _HEADER.pack(MAGIC, version, mtype, flags, seq & 0xFFFFFFFF) + payload
    return body + _CRC.pack(crc32(body))


def encode_command(seq: int, activations: np.ndarray, host_time_us: int = 0,
                   all_off: bool = False, session: int = 1, module: int = 0) -> bytes:
    """One COMMAND frame; activations are sanitised by :func:`quantise` (zeros for ALL_OFF)."""
    q = quantise(activations)
    if not 1 <= q.size <= MAX_COILS:
        raise ProtocolError(f"a module has 1..{MAX_COILS} coils, got {q.size}")
    if not 0 <= module < MAX_MODULES:
        raise ProtocolError(f"module id must be in 0..{MAX_MODULES - 1}, got {module}")
    if not 0 < session <= 0xFFFFFFFF:
        raise ProtocolError(f"session id must be a non-zero u32, got {session}")
    if all_off:
        q = np.zeros_like(q)
    payload = _CMD.pack(session, host_time_us & 0xFFFFFFFF, module, 0, q.size) + q.tobytes()
    return encode_frame(COMMAND, FLAG_ALL_OFF if all_off else 0, seq, payload, VERSION)


def encode_ack(seq: int, cmd_seq: int, host_time_us: int = 0, status: int = 0,
               rx_errors: int = 0, currents_a: np.ndarray | None = None, session: int = 1,
               boot_id: int = 1, module: int = 0) -> bytes:
    """One ACK frame; currents in A are sent as i16 milliamperes (NaN -> unknown)."""
    c = np.zeros(0) if currents_a is None else np.asarray(currents_a, dtype=float).ravel()
    ma = np.where(np.isfinite(c), np.clip(np.rint(np.nan_to_num(c) * 1000.0), -32767, 32767),
                  CURRENT_UNKNOWN).astype("<i2")
    payload = _ACK.pack(session & 0xFFFFFFFF, cmd_seq & 0xFFFFFFFF, host_time_us & 0xFFFFFFFF,
                        boot_id & 0xFFFFFFFF, module, status & 0xFF, rx_errors & 0xFFFF,
                        ma.size) + ma.tobytes()
    return encode_frame(ACK, 0, seq, payload, VERSION)


def encode_error(seq: int, reason: int, module: int, boot_id: int, detail: int,
                 rejected: bytes, version_min: int = VERSION_MIN,
                 version_max: int = VERSION) -> bytes:
    """One ERROR frame for the ``rejected`` frame (its first 16 bytes are echoed)."""
    echo = bytes(rejected[:16]).ljust(16, b"\x00")
    payload = _ERR.pack(reason, module, version_min, version_max, boot_id & 0xFFFFFFFF,
                        detail & 0xFFFFFFFF, echo)
    return encode_frame(ERROR, 0, seq, payload, version_max)


def encode_positions(seq: int, capture_us: int, send_us: int, positions_m: np.ndarray) -> bytes:
    """One POSITIONS frame (float32 metres)."""
    p = np.asarray(positions_m, dtype="<f4").reshape(-1, 2)
    if p.shape[0] > MAX_BALLS:
        raise ProtocolError(f"at most {MAX_BALLS} balls per frame, got {p.shape[0]}")
    payload = _POS.pack(capture_us, send_us, p.shape[0], b"\x00" * 3) + p.tobytes()
    return encode_frame(POSITIONS, 0, seq, payload, VERSION)


def encode_image(seq: int, capture_us: int, send_us: int, image: np.ndarray) -> bytes:
    """One IMAGE frame of an 8-bit (H, W) or (H, W, C) image."""
    a = np.ascontiguousarray(image, dtype=np.uint8)
    if a.ndim == 2:
        h, w, c = a.shape[0], a.shape[1], 1
    elif a.ndim == 3:
        h, w, c = a.shape
    else:
        raise ProtocolError(f"image must be (H, W) or (H, W, C), got shape {a.shape}")
    if a.size > MAX_IMAGE_BYTES:
        raise ProtocolError(f"image of {a.size} bytes exceeds {MAX_IMAGE_BYTES}")
    payload = _IMG.pack(capture_us, send_us, w, h, c, 0, b"\x00\x00") + a.tobytes()
    return encode_frame(IMAGE, 0, seq, payload, VERSION)


def encode_v1_command(seq: int, n_coils: int, host_time_us: int = 0,
                      all_off: bool = True) -> bytes:
    """A version-1 COMMAND with zero codes (the PC's legacy probe: ALL_OFF by default)."""
    payload = _V1_CMD.pack(host_time_us & 0xFFFFFFFF, n_coils) + bytes(2 * n_coils)
    return encode_frame(COMMAND, FLAG_ALL_OFF if all_off else 0, seq, payload, LEGACY_VERSION)


def _checked(frame: bytes | bytearray | memoryview) -> tuple[bytes, int, int, int, int, int]:
    b = bytes(frame)
    n = len(b)
    if n < MIN_FRAME:
        raise ProtocolError(f"frame of {n} bytes is shorter than header + CRC")
    (crc_rx,) = _CRC.unpack_from(b, n - CRC_SIZE)
    if crc32(memoryview(b)[: n - CRC_SIZE]) != crc_rx:
        raise ProtocolError("CRC mismatch")
    magic, version, mtype, flags, seq = _HEADER.unpack_from(b, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic 0x{magic:02x}")
    return b, n, version, mtype, flags, seq


def decode_v1(frame: bytes | bytearray | memoryview) -> V1AckMsg:
    """A version-1 ACK (CRC checked); ProtocolError for anything else."""
    b, n, version, mtype, _, seq = _checked(frame)
    if version != LEGACY_VERSION or mtype != ACK:
        raise ProtocolError("not a version-1 ACK")
    m = n - MIN_FRAME
    if m < _V1_ACK.size:
        raise ProtocolError("v1 ACK payload too short")
    cseq, t_us, status, _, _, k = _V1_ACK.unpack_from(b, HEADER_SIZE)
    if m != _V1_ACK.size + 2 * k:
        raise ProtocolError(f"v1 ACK with {k} currents has {m} payload bytes")
    return V1AckMsg(seq, cseq, t_us, status, k)


def decode(frame: bytes | bytearray | memoryview) -> Message:
    """Parse and check one frame; raises :class:`ProtocolError` on anything invalid.

    ERROR frames are decoded whatever their version byte (their layout is the same
    in every version); any other frame must be version :data:`VERSION`.
    """
    b, n, version, mtype, flags, seq = _checked(frame)
    m = n - MIN_FRAME
    if mtype == ERROR:
        if m != _ERR.size:
            raise ProtocolError(f"ERROR has {m} payload bytes, not {_ERR.size}")
        if flags:
            raise ProtocolError(f"ERROR flags 0x{flags:02x}: reserved bits set")
        reason, module, vmin, vmax, boot, detail, echo = _ERR.unpack_from(b, HEADER_SIZE)
        return ErrorMsg(seq, reason, module, vmin, vmax, boot, detail, echo, version)
    if version != VERSION:
        raise ProtocolError(f"protocol version {version} (this end speaks {VERSION})",
                            version=version)
    if mtype == COMMAND:
        if m < _CMD.size:
            raise ProtocolError("COMMAND payload too short")
        session, t_us, module, res, k = _CMD.unpack_from(b, HEADER_SIZE)
        if m != _CMD.size + 2 * k or k == 0:
            raise ProtocolError(f"COMMAND for {k} coils has {m} payload bytes")
        if flags & ~FLAG_ALL_OFF or res or session == 0:
            raise ProtocolError("COMMAND with a reserved field set or session 0")
        codes = np.frombuffer(b, dtype="<u2", count=k, offset=HEADER_SIZE + _CMD.size).copy()
        return CommandMsg(seq, codes, t_us, bool(flags & FLAG_ALL_OFF), session, module)
    if flags:
        raise ProtocolError(f"{TYPE_NAMES.get(mtype, 'frame')} flags 0x{flags:02x}: "
                            "reserved bits set")
    if mtype == ACK:
        if m < _ACK.size:
            raise ProtocolError("ACK payload too short")
        session, cseq, t_us, boot, module, status, rx_err, k = _ACK.unpack_from(b, HEADER_SIZE)
        if m != _ACK.size + 2 * k:
            raise ProtocolError(f"ACK with {k} currents has {m} payload bytes")
        if status & _STATUS_RESERVED:
            raise ProtocolError(f"ACK status 0x{status:02x}: reserved bits set")
        # struct, not numpy: an ACK is decoded every control tick and 16 values are
        # cheaper unpacked than wrapped (6 us against 15 us here).
        vals = struct.unpack_from(f"<{k}h", b, HEADER_SIZE + _ACK.size)
        cur = np.array(vals, dtype=float) / 1000.0
        if CURRENT_UNKNOWN in vals:
            cur[np.array(vals) == CURRENT_UNKNOWN] = np.nan
        return AckMsg(seq, cseq, t_us, status, rx_err, cur, session, boot, module)
    if mtype == POSITIONS:
        if m < _POS.size:
            raise ProtocolError("POSITIONS payload too short")
        cap, snd, k, res = _POS.unpack_from(b, HEADER_SIZE)
        if m != _POS.size + 8 * k:
            raise ProtocolError(f"POSITIONS for {k} balls has {m} payload bytes")
        if any(res):
            raise ProtocolError("POSITIONS reserved bytes set")
        p = np.frombuffer(b, dtype="<f4", count=2 * k, offset=HEADER_SIZE + _POS.size)
        return PositionsMsg(seq, cap, snd, p.astype(float).reshape(k, 2))
    if mtype == IMAGE:
        if m < _IMG.size:
            raise ProtocolError("IMAGE payload too short")
        cap, snd, w, h, c, enc, res = _IMG.unpack_from(b, HEADER_SIZE)
        if enc != 0:
            raise ProtocolError(f"IMAGE encoding {enc} unknown")
        if any(res):
            raise ProtocolError("IMAGE reserved bytes set")
        if w * h * c != m - _IMG.size or w == 0 or h == 0 or c == 0:
            raise ProtocolError(f"IMAGE {w}x{h}x{c} has {m - _IMG.size} pixel bytes")
        img = np.frombuffer(b, dtype=np.uint8, count=w * h * c,
                            offset=HEADER_SIZE + _IMG.size).reshape(h, w, c)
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


# The device side moved to magman.protocol_device, which imports this module: the old
# path warns (one release), not an import back up.
__getattr__ = moved_names(__name__, {"DeviceEndpoint": "magman.protocol_device"})
