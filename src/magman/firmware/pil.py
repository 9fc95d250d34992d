"""Processor in the loop: the control step in the emulated microcontroller, over its serial link.

The controller device firmware (``firmware/target/main_pil.c``, built by
:func:`magman.firmware.cross.build_pil_elf`) runs in ``qemu-system-arm``;
:class:`PILControlStep` talks to it with the frames below (docs/protocol.md,
"Controller device"): CONFIG (the flat configuration), MEASUREMENT per tick, STEP
back.
"""

from __future__ import annotations

import contextlib
import struct
import subprocess
from typing import Any

import numpy as np

from magman.firmware.c_step import FirmwareStep
from magman.firmware.cross import build_pil_elf, cross_compiler, qemu_arm, qemu_command
from magman.firmware.host import MAX_MEAS
from magman.measurement import Command
from magman.params import ParameterError
from magman.protocol import CobsStream, ProtocolError, cobs_encode_frame, crc32, encode_frame

# message types: frames as every magman frame, COBS-encoded and 0x00-delimited on the line
MSG_MEASUREMENT = 0x05
MSG_CONFIG = 0x06
MSG_STEP = 0x07


def encode_config(seq: int, config: np.ndarray, t0_s: float, positions_m: np.ndarray) -> bytes:
    """CONFIG frame: the flat configuration (f64) and the balls' positions at ``t0_s``."""
    cfg = np.ascontiguousarray(config, dtype="<f8")
    pos = np.ascontiguousarray(positions_m, dtype="<f4").reshape(-1, 2)
    payload = struct.pack("<HBBd", cfg.size, pos.shape[0], 0, float(t0_s)) + cfg.tobytes() + \
        pos.tobytes()
    return encode_frame(MSG_CONFIG, 0, seq, payload)


def encode_measurement(seq: int, t_s: float, measurements: Any, n_balls: int,
                       driver_status: Any = None) -> bytes:
    """MEASUREMENT frame: the tick time and the frames delivered since the last tick."""
    ms = list(measurements)[-MAX_MEAS:]
    drv, age = 0, 0.0
    if driver_status is not None:
        drv = 1 if driver_status.ok else 2
        age = float(driver_status.last_ack_age_s)
    body = [struct.pack("<dBBBBf", float(t_s), n_balls, len(ms), drv, 0, age)]
    for m in ms:
        pos = np.asarray(m.positions_m, dtype="<f4").reshape(n_balls, 2)
        body.append(struct.pack("<di", float(m.capture_s), int(m.frame_id)) + pos.tobytes())
    return encode_frame(MSG_MEASUREMENT, 0, seq, b"".join(body))


def decode_step(frame: bytes) -> dict[str, Any]:
    """A STEP frame's fields (CRC checked): activations, estimate, forces, faults."""
    if len(frame) < 24 or frame[0] != 0x4D or frame[2] != MSG_STEP:
        raise ProtocolError("not a STEP frame")
    if crc32(frame[:-4]) != struct.unpack("<I", frame[-4:])[0]:
        raise ProtocolError("STEP frame fails its CRC")
    answered, faults, k, b, flag = struct.unpack("<IIHBB", frame[8:20])
    codes = np.frombuffer(frame, "<u2", k, 20)
    rest = np.frombuffer(frame, "<f4", 8 * b, 20 + 2 * k).reshape(b, 8) if b else \
        np.zeros((0, 8), np.float32)
    return {"answered": answered, "faults": faults, "all_off": bool(frame[3] & 1),
            "flag": flag, "activations": codes.astype(float) / 65535.0,
            "estimate": rest[:, :4].astype(float), "force_desired": rest[:, 4:6].astype(float),
            "force_model": rest[:, 6:8].astype(float)}


class PILControlStep(FirmwareStep):
    """The control step in the emulated microcontroller (processor in the loop).

    Starts ``qemu-system-arm`` with the controller device firmware
    (:func:`build_pil_elf`), its USART on a loopback TCP socket, configures it
    with the scenario (CONFIG) and then runs every tick over the serial link:
    MEASUREMENT out, STEP back.  Same interface as
    :class:`magman.step.ControlStep` (``reset``, ``step``, ``surface``).  The
    emulator runs free (no -icount); the round trip (~160 bytes on the emulated
    serial line per tick) measured 0.7 ms median here, with TCP_NODELAY on both
    ends (without it, Nagle and delayed ACKs add 40 ms).

    Parameters
    ----------
    scenario : Scenario
        As for :class:`CControlStep`.
    timeout_s : float
        Longest wait for a STEP reply before the step gives all-off [s].
    """

    def __init__(self, scenario: Any, timeout_s: float = 0.05) -> None:
        import socket
        import time

        from magman.surface import Bowl

        if qemu_arm() is None or cross_compiler() is None:
            raise ParameterError("controller.backend = 'pil' needs qemu-system-arm and "
                                 "arm-none-eabi-gcc")
        super().__init__(scenario)
        self.timeout_s = float(timeout_s)
        p = scenario.platform
        self.surface = Bowl(p.surface).centre(p.ball.radius_m)
        self.elf = build_pil_elf()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        serial = f"tcp:127.0.0.1:{port},server=on,wait=on,nodelay=on"
        self.proc = subprocess.Popen(qemu_command(self.elf, serial=serial),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError("the emulated controller did not come up") from None
                time.sleep(0.05)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.stream = CobsStream(max_frame=8192)
        self.seq = 0
        self.timeouts = 0
        self.reset()

    def _send(self, frame: bytes) -> int:
        seq = self.seq
        self.sock.sendall(cobs_encode_frame(frame))
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return seq

    def _reply(self, seq: int, timeout_s: float) -> dict[str, Any] | None:
        import time

        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                return None
            if not data:
                raise RuntimeError("the emulated controller closed its serial port")
            for f in self.stream.feed(data):
                try:
                    r = decode_step(bytes(f))
                except ValueError:
                    continue
                if r["answered"] == seq:
                    return r

    def reset(self, t_s: float = 0.0, positions_m: np.ndarray | None = None) -> None:
        """Configure and reset the device (CONFIG); as :meth:`ControlStep.reset`."""
        pos = self._positions(positions_m)
        # Bytes that reach the emulated UART before the firmware has enabled its receiver
        # are lost, so the first CONFIG may go unanswered: send it again (a CONFIG is
        # idempotent: it configures and resets), for at most 5 s.
        r = None
        for _ in range(10):
            seq = self._send(encode_config(self.seq, self.config, t_s, pos))
            r = self._reply(seq, 0.5)
            if r is not None:
                break
        if r is None or r["faults"] != 0:
            raise RuntimeError("the emulated controller did not accept its configuration")
        self.supervisor.counts = {}

    def step(self, t_s: float, measurements: Any, driver_status: Any = None) -> Any:
        """One tick on the device; a missing or bad reply gives all coils off."""
        b = self.n_balls
        seq = self._send(encode_measurement(self.seq, t_s, measurements, b, driver_status))
        r = self._reply(seq, self.timeout_s)
        if r is None:
            self.timeouts += 1
            z = np.zeros((b, 2))
            return Command(t_s=float(t_s), activations=np.zeros(self.n_coils),
                           estimate=np.full((b, 4), np.nan), force_desired=z, force_model=z,
                           all_off=True, faults=("controller_timeout",))
        faults = self._count_faults(r["faults"])
        return Command(t_s=float(t_s), activations=r["activations"], estimate=r["estimate"],
                       force_desired=r["force_desired"], force_model=r["force_model"],
                       all_off=r["all_off"], faults=faults, reference=None)

    def close(self) -> None:
        """Stop the emulator."""
        with contextlib.suppress(Exception):
            self.sock.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
