"""Drivers that speak the wire protocol (:mod:`magman.protocol`) to a device.

:class:`ProtocolDriver` does what every link shares: it sanitises and
quantises the activations (NaN -> 0, clipped to [0, 1]), numbers the commands,
reads the device's acknowledgements without waiting for them, and reports the
link's health.  Subclasses only move bytes: :class:`UdpDriver` (one datagram
per frame; also ``twin://``) and :class:`SerialDriver` (COBS frames through
pyserial).  No call blocks the control loop: writes are non-blocking (a frame
that does not fit the OS buffer is dropped and counted) and acknowledgements
are drained with zero timeout.
"""

from __future__ import annotations

import errno
import socket
import time
from abc import abstractmethod

import numpy as np

from magman import protocol
from magman.drivers.base import Driver, DriverStatus

ACK_TIMEOUT_S = 0.1
"""A link without an acknowledgement for this long is reported as not ok [s]."""


class ProtocolDriver(Driver):
    """Sequence numbers, acknowledgements and health of a protocol link.

    Parameters
    ----------
    n_coils : int
        Coils of the device.
    check : bool
        On ``configure``, send an ALL_OFF command and wait up to
        ``check_timeout_s`` for its ACK (a missing device is a ValueError).
    check_timeout_s : float
        How long ``configure`` waits [s].
    """

    def __init__(self, n_coils: int, check: bool = True, check_timeout_s: float = 0.5) -> None:
        self.n_coils = int(n_coils)
        self.check = bool(check)
        self.check_timeout_s = float(check_timeout_s)
        self.seq = 0
        self.sent = 0
        self.dropped = 0
        self.acked = 0
        self.watchdog_reports = 0
        self.device_rx_errors = 0
        self.last_ack_s = float("nan")
        self.last_acked_seq = -1
        self.currents = np.full(self.n_coils, np.nan)
        self.last_error = ""

    # -- bytes (subclasses) ----------------------------------------------------------------
    @abstractmethod
    def _write(self, frame: bytes) -> bool:
        """Send one frame without blocking; False if it could not be sent."""

    @abstractmethod
    def _read_frames(self) -> list[bytes]:
        """Frames received so far, without blocking."""

    def _close_port(self) -> None:
        return None

    # -- Driver ----------------------------------------------------------------------------
    def configure(self) -> None:
        """Check the device by an ALL_OFF round trip (if ``check``), repeated every 0.1 s
        until ``check_timeout_s`` (a device that is still starting answers a later one)."""
        if not self.check:
            return
        t_end = time.monotonic() + self.check_timeout_s
        t_next = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= t_next:
                self.all_off()
                t_next = time.monotonic() + 0.1
            self._drain()
            if self.acked:
                return
            time.sleep(0.002)
        self._close_port()
        why = f": {self.last_error}" if self.last_error else ""
        raise ValueError(f"driver {self.url}: no device answered within "
                         f"{self.check_timeout_s:g} s{why}")

    def send(self, activations: np.ndarray) -> None:
        """Command activations (K,): NaN -> 0, clipped to [0, 1], 16-bit codes."""
        u = np.asarray(activations, dtype=float).ravel()
        if u.size != self.n_coils:
            raise ValueError(f"driver {self.url}: {u.size} activations for {self.n_coils} coils")
        self._send(u, all_off=False)

    def all_off(self) -> None:
        """An ALL_OFF command (works in any state; errors are recorded, not raised)."""
        self._send(np.zeros(self.n_coils), all_off=True)

    def _send(self, u: np.ndarray, all_off: bool) -> None:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        frame = protocol.encode_command(self.seq, u, protocol.us(time.monotonic()), all_off)
        try:
            ok = self._write(frame)
        except OSError as exc:
            ok, self.last_error = False, str(exc)
        if ok:
            self.sent += 1
        else:
            self.dropped += 1
        self._drain()

    def _drain(self) -> None:
        try:
            frames = self._read_frames()
        except OSError as exc:
            self.last_error = str(exc)
            return
        now = time.monotonic()
        for f in frames:
            try:
                msg = protocol.decode(f)
            except protocol.ProtocolError:
                continue
            if not isinstance(msg, protocol.AckMsg):
                continue
            self.acked += 1
            self.last_ack_s = now
            self.last_acked_seq = msg.cmd_seq
            self.device_rx_errors = msg.rx_errors
            if msg.status & protocol.STATUS_WATCHDOG_TRIPPED:
                self.watchdog_reports += 1
            if msg.status & protocol.STATUS_CURRENTS_VALID and msg.currents_a.size == self.n_coils:
                self.currents = msg.currents_a

    def status(self) -> DriverStatus:
        """Health: ok while ACKs arrive within :data:`ACK_TIMEOUT_S`."""
        self._drain()
        age = time.monotonic() - self.last_ack_s if self.acked else float("nan")
        ok = self.acked > 0 and age <= ACK_TIMEOUT_S
        msg = "ok" if ok else (f"no acknowledgement for {age:.3f} s" if self.acked else
                               "no acknowledgement yet")
        if self.last_error:
            msg += f" (last error: {self.last_error})"
        return DriverStatus(ok=ok, sent=self.sent, acked=self.acked, last_ack_age_s=age,
                            currents_a=tuple(float(c) for c in self.currents), message=msg)

    def stats(self) -> dict:
        """Counters for a run report (SI)."""
        return {"driver": self.url, "commands_sent": self.sent, "commands_dropped": self.dropped,
                "acks": self.acked, "device_watchdog_reports": self.watchdog_reports,
                "device_rx_errors": self.device_rx_errors}

    def close(self) -> None:
        """All off, read the last ACKs, release the port."""
        try:
            self.all_off()
            time.sleep(0.005)
            self._drain()
        finally:
            self._close_port()


class UdpDriver(ProtocolDriver):
    """The protocol over UDP: one frame per datagram (``udp://HOST:PORT``, ``twin://HOST:PORT``).

    Parameters
    ----------
    host, port : str, int
        The device's address.
    n_coils : int
        Coils of the device.
    url : str
        For reports.
    check, check_timeout_s
        See :class:`ProtocolDriver`.
    """

    def __init__(self, host: str, port: int, n_coils: int, url: str = "",
                 check: bool = True, check_timeout_s: float = 0.5) -> None:
        super().__init__(n_coils, check, check_timeout_s)
        self.url = url or f"udp://{host}:{port}"
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"driver {self.url}: unknown host {host!r} ({exc.strerror})") \
                from None
        fam, _, _, _, addr = infos[0]
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.connect(addr)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"driver {self.url}: {exc.strerror}") from None

    def _write(self, frame: bytes) -> bool:
        try:
            self.sock.send(frame)
            return True
        except BlockingIOError:
            return False
        except ConnectionRefusedError:  # ICMP port unreachable from an earlier datagram
            self.last_error = "connection refused (nothing listening)"
            return False

    def _read_frames(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(65536))
            except BlockingIOError:
                return out
            except ConnectionRefusedError:
                self.last_error = "connection refused (nothing listening)"
                return out
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return out
                raise

    def _close_port(self) -> None:
        self.sock.close()


class SerialDriver(ProtocolDriver):
    """The protocol on a serial line through pyserial: COBS frames, 0x00-delimited.

    ``serial:///dev/ttyUSB0?baud=921600``.  A 16-coil COMMAND is 50 bytes, 52 on
    the line (COBS overhead + delimiter), 520 bits with 8N1: at 270 Hz the line
    needs 140 kbit/s each way (an ACK with 16 currents, 58 bytes, needs 162 kbit/s);
    921600 baud leaves a factor of 5.

    Parameters
    ----------
    port : str
        Device path (or any pyserial URL, e.g. ``loop://``).
    baud : int
        Line rate.
    n_coils : int
        Coils of the device.
    url : str
        For reports.
    check, check_timeout_s
        See :class:`ProtocolDriver`.
    """

    def __init__(self, port: str, baud: int, n_coils: int, url: str = "",
                 check: bool = True, check_timeout_s: float = 0.5) -> None:
        import serial  # pyserial

        super().__init__(n_coils, check, check_timeout_s)
        self.url = url or f"serial://{port}?baud={baud}"
        self.stream = protocol.CobsStream()
        try:
            self.port = serial.serial_for_url(port, baudrate=int(baud), timeout=0,
                                              write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ValueError(f"driver {self.url}: cannot open {port!r} ({exc})") from None
        self._serial_timeout = serial.SerialTimeoutException

    def _write(self, frame: bytes) -> bool:
        data = protocol.cobs_encode_frame(frame)
        try:
            n = self.port.write(data)
        except self._serial_timeout:
            return False
        return n is None or n == len(data)

    def _read_frames(self) -> list[bytes]:
        n = self.port.in_waiting
        return self.stream.feed(self.port.read(n)) if n else []

    def _close_port(self) -> None:
        self.port.close()
