"""``twin://HOST:PORT``: the measurements the twin's camera streams (positions or frames).

The camera sends length-prefixed :mod:`magman.protocol` frames over TCP:
POSITIONS (a calibrated tracker) or IMAGE (raw frames, detected here by a
:class:`~magman.sources.frames.FrameMeasurer`).  Both carry the camera's own
capture and send times; a :class:`~magman.sources.background.ClockMap` maps them
to the loop's clock.  Delivery is when the measurement is ready for the loop
(after detection for frames).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import numpy as np

from magman import protocol
from magman.measurement import Measurement
from magman.sources.background import ClockMap, ThreadedSource
from magman.sources.frames import FrameMeasurer


class TwinSource(ThreadedSource):
    """Reads the twin's camera stream on a thread.

    Parameters
    ----------
    measurer_factory : callable
        Builds the :class:`FrameMeasurer` at the first IMAGE (or in
        :meth:`prepare_frames`); not needed for positions.
    connect_timeout_s : float
        How long ``configure`` tries to connect [s].
    """

    def __init__(self, host: str, port: int, measurer_factory: Callable[[], FrameMeasurer],
                 clock: Callable[[], float] = time.monotonic, url: str = "",
                 connect_timeout_s: float = 1.0) -> None:
        super().__init__(url or f"twin://{host}:{port}", clock)
        self.host, self.port = host, int(port)
        self._factory = measurer_factory
        self.measurer: FrameMeasurer | None = None
        self.connect_timeout_s = float(connect_timeout_s)
        self.sock: socket.socket | None = None
        self.clock_map = ClockMap()
        self.decode_errors = 0
        self.kind = ""
        self._buf = bytearray()

    def _open(self) -> None:
        try:
            self.sock = socket.create_connection((self.host, self.port),
                                                 timeout=self.connect_timeout_s)
        except OSError as exc:
            raise ValueError(f"source {self.url}: no twin camera there "
                             f"({exc.strerror or exc})") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.settimeout(0.2)

    def prepare_frames(self) -> None:
        """Build and compile the detector now (before the clock runs), not at the first frame."""
        if self.measurer is None:
            self.measurer = self._factory()
            self.measurer.warm_up()

    def _recv_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            if self._stop.is_set():
                raise EOFError("stopped")
            try:
                chunk = self.sock.recv(max(n - len(self._buf), 1 << 16))
            except TimeoutError:
                continue
            if not chunk:
                raise EOFError("the twin closed the stream")
            self._buf += chunk
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _read(self) -> Measurement | None:
        try:
            frame = protocol.read_length_prefixed(self._recv_exact)
        except EOFError:
            if self._stop.is_set():
                return None
            raise
        arrival = self.clock()
        try:
            msg = protocol.decode(frame)
        except protocol.ProtocolError as exc:
            if exc.version is not None:  # a camera of another version: say so, not silence
                raise ValueError(f"source {self.url}: the camera sends {exc}") from None
            self.decode_errors += 1
            return None
        if isinstance(msg, protocol.PositionsMsg):
            self.kind = "positions"
            pos = msg.positions_m
        elif isinstance(msg, protocol.ImageMsg):
            self.kind = "frames"
            if self.measurer is None:
                self.measurer = self._factory()
            img = msg.image if msg.image.ndim == 3 else np.repeat(msg.image[:, :, None], 3, 2)
            pos = self.measurer.measure(img)
        else:
            self.decode_errors += 1
            return None
        off = self.clock_map.update(arrival, msg.send_us * 1e-6)
        return Measurement(capture_s=msg.capture_us * 1e-6 + off, delivery_s=self.clock(),
                           positions_m=pos, source=self.url, frame_id=int(msg.seq))

    def _release(self) -> None:
        if self.sock is not None:
            self.sock.close()

    def stats(self) -> dict:
        """Counters, plus the camera kind, clock offset and detection times."""
        d = {**super().stats(), "camera": self.kind, "decode_errors": self.decode_errors,
             "clock_offset_s": self.clock_map.offset_s}
        if self.measurer is not None and self.measurer.processing_s:
            p = np.array(self.measurer.processing_s)
            d.update({"detect_p50_s": float(np.percentile(p, 50)),
                      "detect_p99_s": float(np.percentile(p, 99))})
        return d
