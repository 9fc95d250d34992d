"""Drivers that speak the wire protocol (:mod:`magman.protocol`, version 2) to coil modules.

:class:`ProtocolDriver` is the PC side of docs/protocol.md, section 9: it draws
a session id per run, probes every module with ALL_OFF at ``configure`` (and
recognises a version-1 device or an ERROR reply by name), sanitises and
quantises the activations (NaN -> 0, clipped to [0, 1]) and sends each module
its coils every tick, accepts an ACK only for a command it sent in this session
with the matching echoed time, judges each module's liveness from its newest
commands, notices a module that rebooted, and reports round-trip times.  Links
only move bytes: :class:`UdpLink` (one datagram per frame, kernel receive
timestamps) and :class:`SerialLink` (COBS frames through pyserial).  No call
blocks the control loop: writes are non-blocking (a frame that does not fit the
OS buffer is dropped and counted) and replies are drained with zero timeout.
"""

from __future__ import annotations

import collections
import errno
import socket
import struct
import sys
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from magman import protocol
from magman.drivers.base import Driver, DriverStatus

ACK_TIMEOUT_S = protocol.ACK_TIMEOUT_S
"""A command unanswered for this long makes its module not ok [s] (docs/protocol.md, 9)."""
HISTORY = 1024
"""Commands per module whose ACKs are still accepted."""
CLOSE_WAIT_S = 0.020
"""``close`` waits this long at most for the ACKs of its ALL_OFF [s]."""
BUSY_ROUNDS = 3
"""SESSION_BUSY answers to this many probe rounds: the module is in use."""

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux")
                          else None)
_U32 = 0xFFFFFFFF


# -- links: bytes only ------------------------------------------------------------------------

class Link(ABC):
    """One endpoint's byte pipe (a UDP address or a serial port)."""

    url: str = ""
    last_error: str = ""

    @abstractmethod
    def write(self, frame: bytes) -> bool:
        """Send one frame without blocking; False if it could not be sent."""

    @abstractmethod
    def read(self) -> list[tuple[bytes, float]]:
        """Frames received so far with their arrival times (``time.monotonic``), no blocking."""

    def close(self) -> None:
        """Release the port."""
        return None


class UdpLink(Link):
    """One frame per datagram to ``HOST:PORT``; arrivals stamped by the kernel (SO_TIMESTAMPNS).

    Raises
    ------
    ValueError
        Unknown host or an address that cannot be used.
    """

    def __init__(self, host: str, port: int, url: str = "") -> None:
        self.url = url or f"udp://{host}:{port}"
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise ValueError(f"driver {self.url}: unknown host {host!r} ({exc.strerror})") \
                from None
        fam, _, _, _, addr = infos[0]
        self.sock = socket.socket(fam, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.stamped = False
        if _SO_TIMESTAMPNS is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.stamped = True
            except OSError:
                pass
        try:
            self.sock.connect(addr)
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"driver {self.url}: {exc.strerror}") from None

    def write(self, frame: bytes) -> bool:
        """Send one datagram (False when the buffer is full or nothing listens)."""
        try:
            self.sock.send(frame)
            return True
        except BlockingIOError:
            return False
        except ConnectionRefusedError:  # ICMP port unreachable from an earlier datagram
            self.last_error = "connection refused (nothing listening)"
            return False

    def read(self) -> list[tuple[bytes, float]]:
        """Every datagram waiting, each with the kernel's arrival time moved to monotonic."""
        out: list[tuple[bytes, float]] = []
        anc = socket.CMSG_SPACE(16)
        mono = real = 0.0
        while True:
            try:
                data, cmsg, _, _ = self.sock.recvmsg(65536, anc)
            except BlockingIOError:
                return out
            except ConnectionRefusedError:
                self.last_error = "connection refused (nothing listening)"
                return out
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return out
                raise
            if not out:
                mono, real = time.monotonic(), time.time()
            t = mono
            for level, kind, blob in cmsg:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(blob) >= 16:
                    sec, ns = struct.unpack_from("qq", blob)
                    t = min(mono, mono - (real - (sec + ns * 1e-9)))
            out.append((data, t))

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class SerialLink(Link):
    """COBS frames, 0x00-delimited, through pyserial (``serial:///dev/ttyUSB0?baud=921600``).

    Arrival times are when the PC reads the bytes (at most one control period late).
    """

    def __init__(self, port: str, baud: int, url: str = "") -> None:
        import serial  # pyserial

        self.url = url or f"serial://{port}?baud={baud}"
        self.stream = protocol.CobsStream(max_frame=protocol.MAX_DEVICE_FRAME)
        try:
            self.port = serial.serial_for_url(port, baudrate=int(baud), timeout=0,
                                              write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ValueError(f"driver {self.url}: cannot open {port!r} ({exc})") from None
        self._serial_timeout = serial.SerialTimeoutException

    def write(self, frame: bytes) -> bool:
        """Write one COBS frame (False when it did not fit)."""
        data = protocol.cobs_encode_frame(frame)
        try:
            n = self.port.write(data)
        except self._serial_timeout:
            return False
        return n is None or n == len(data)

    def read(self) -> list[tuple[bytes, float]]:
        """Frames completed by the bytes waiting."""
        n = self.port.in_waiting
        now = time.monotonic()
        return [(f, now) for f in self.stream.feed(self.port.read(n))] if n else []

    def close(self) -> None:
        """Close the port."""
        self.port.close()


# -- modules ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModuleSpec:
    """Where one module is and which platform coils it drives.

    Attributes
    ----------
    link : int
        Index of its endpoint among the driver's links.
    module_id : int
        Its id on that endpoint (0..254).
    coils : tuple of int
        Platform coil index of the module's coil 0, 1, ... (its own order).
    """

    link: int
    module_id: int
    coils: tuple[int, ...]


class _ModuleState:
    """The PC's view of one module: sent commands, ACKs, liveness, boot id, counters."""

    def __init__(self, spec: ModuleSpec, link: Link) -> None:
        self.spec = spec
        self.link = link
        self.coils = np.asarray(spec.coils, dtype=int)
        self.whole: bool = False  # the only module, platform order: no indexing per tick
        self.name = f"module {spec.module_id} of {link.url}"
        self.history: dict[int, list] = {}  # seq -> [send_s, host_us, acked]
        self.order: collections.deque[int] = collections.deque()
        self.owed: collections.deque[tuple[int, float]] = collections.deque()
        self.owed_since: float | None = None
        self.newest_in_time: int | None = None
        self.boot_id: int | None = None
        self.answered = False
        self.refused = False  # an ERROR reply to the probe
        self.busy = 0
        self.sent = self.dropped = self.acks = self.late = self.duplicate = 0
        self.rejected = self.watchdog_reports = self.rx_errors = 0
        self.rtts: list[float] = []
        self.currents = np.full(len(spec.coils), np.nan)

    def sent_command(self, seq: int, t: float, host_us: int) -> None:
        self.history[seq] = [t, host_us, False]
        self.order.append(seq)
        if len(self.order) > HISTORY:
            self.history.pop(self.order.popleft(), None)
        self.owed.append((seq, t))
        if len(self.owed) > HISTORY:
            self.owed.popleft()  # owed_since keeps the older time
        if self.owed_since is None:
            self.owed_since = t

    def in_time(self, seq: int) -> None:
        """An ACK for ``seq`` came within the timeout: nothing up to it is owed any more."""
        if self.newest_in_time is not None and not protocol.seq_newer(seq, self.newest_in_time):
            return
        self.newest_in_time = seq
        popped = False
        while self.owed and not protocol.seq_newer(self.owed[0][0], seq):
            self.owed.popleft()
            popped = True
        if popped or not self.owed:
            self.owed_since = self.owed[0][1] if self.owed else None

    def stats(self) -> dict:
        r = np.array(self.rtts)
        return {"endpoint": self.link.url, "module": self.spec.module_id,
                "coils": list(self.spec.coils),
                "boot_id": None if self.boot_id is None else f"0x{self.boot_id:08x}",
                "commands_sent": self.sent, "commands_dropped": self.dropped,
                "acks": self.acks, "acks_late": self.late, "acks_duplicate": self.duplicate,
                "acks_rejected": self.rejected, "device_watchdog_reports": self.watchdog_reports,
                "device_rx_errors": self.rx_errors, **_rtt_stats(r)}


def _rtt_stats(r: np.ndarray) -> dict:
    if not r.size:
        return {"rtt_p50_s": None, "rtt_p99_s": None, "rtt_max_s": None}
    return {"rtt_p50_s": float(np.percentile(r, 50)), "rtt_p99_s": float(np.percentile(r, 99)),
            "rtt_max_s": float(r.max())}


_PROBE_ERROR_RANK = {protocol.ERR_BAD_VERSION: 0, protocol.ERR_BAD_MODULE: 1,
                     protocol.ERR_BAD_COIL_COUNT: 2}
"""Which refusal of the probe :meth:`ProtocolDriver.configure` names when several come."""


def _describe_error(err: protocol.ErrorMsg, where: str, n_sent: dict) -> str:
    """One line for an ERROR reply, naming the reason, the values and (BAD_VERSION) versions."""
    r = err.reason
    if r == protocol.ERR_BAD_VERSION:
        have = (f"version {err.version_max}" if err.version_min == err.version_max
                else f"versions {err.version_min}..{err.version_max}")
        return (f"{where}the device speaks protocol {have}, this PC speaks version "
                f"{protocol.VERSION} (it rejected our version-{err.echo_version} frame; "
                "update the module firmware to docs/protocol.md)")
    if r == protocol.ERR_BAD_COIL_COUNT:
        return (f"{where}module {err.module} has {err.detail} coils, the driver sends it "
                f"{n_sent.get(err.module, '?')} (driver URL option modules=)")
    if r == protocol.ERR_BAD_MODULE:
        return (f"{where}the endpoint serves {err.detail} module(s) (ids 0..{err.detail - 1}), "
                f"the driver addresses {len(n_sent)} (driver URL option modules=)")
    if r == protocol.ERR_SESSION_BUSY:
        return (f"{where}module {err.module} is in use by session 0x{err.detail:08x} "
                "(another PC is driving it)")
    return (f"{where}the device rejected our COMMAND: {err.reason_name} "
            f"(detail {err.detail}, module {err.module})")


# -- the driver -------------------------------------------------------------------------------

class ProtocolDriver(Driver):
    """The PC side of the protocol over one or more links to one or more modules.

    Parameters
    ----------
    modules : list of ModuleSpec
        Every module, with its endpoint and its platform coils (each coil exactly once).
    check : bool
        On ``configure``, probe every module with ALL_OFF and wait up to
        ``check_timeout_s`` for the ACKs (a missing device, an ERROR reply or a
        version-1 device is a ValueError naming it).
    check_timeout_s : float
        How long ``configure`` waits [s].
    """

    def __init__(self, links: list[Link], modules: list[ModuleSpec], n_coils: int,
                 url: str = "", check: bool = True, check_timeout_s: float = 0.5) -> None:
        self.links = list(links)
        self.n_coils = int(n_coils)
        self.url = url or " ".join(lk.url for lk in self.links)
        covered = sorted(c for m in modules for c in m.coils)
        if covered != list(range(self.n_coils)):
            raise ValueError(f"driver {self.url}: the modules must cover coils 0..{n_coils - 1} "
                             f"once each, got {covered}")
        self.mods = [_ModuleState(m, self.links[m.link]) for m in modules]
        if len(self.mods) == 1:
            self.mods[0].whole = list(self.mods[0].spec.coils) == list(range(self.n_coils))
        self._zeros = {id(m): np.zeros(len(m.coils)) for m in self.mods}
        self._currents: tuple[float, ...] = (float("nan"),) * self.n_coils
        self._currents_dirty = False
        self._by_key = {(m.spec.link, m.spec.module_id): m for m in self.mods}
        self.check = bool(check)
        self.check_timeout_s = float(check_timeout_s)
        self.session = protocol.new_id()
        self.seq = 0
        self.probing = False
        self.probe_seq = 0
        self.fatal = ""
        self.probe_error = ""
        self.probe_rank = 0
        self.errors_received = self.errors_foreign = self.frames_rejected = 0
        self.acks_unattributed = 0
        self.last_error = ""
        self._closed = False

    def _init_single(self, link: Link, n_coils: int, check: bool, check_timeout_s: float,
                     modules: list[list[int]] | None) -> None:
        """``__init__`` over one link opened by a subclass (closed again if that fails)."""
        try:
            ProtocolDriver.__init__(self, [link], single_link_modules(n_coils, modules),
                                    n_coils, link.url, check, check_timeout_s)
        except BaseException:
            link.close()
            raise

    # -- counters of the whole link (sums over modules) --------------------------------------
    @property
    def sent(self) -> int:
        """COMMAND frames written."""
        return sum(m.sent for m in self.mods)

    @property
    def acked(self) -> int:
        """Accepted ACKs (each command once)."""
        return sum(m.acks for m in self.mods)

    @property
    def dropped(self) -> int:
        """COMMAND frames that could not be written."""
        return sum(m.dropped for m in self.mods)

    # -- Driver ----------------------------------------------------------------------------
    def configure(self) -> None:
        """Probe every module with ALL_OFF every 0.1 s until all answered (docs/protocol.md, 9).

        From the second round on, version-1 ALL_OFFs (the legacy probe) go out too, so
        an old device answers by name, not by silence.
        """
        if not self.check:
            return
        self.probing = True
        try:
            self._probe()
        except BaseException:
            self._emergency_off()
            self._close_links()
            raise
        finally:
            self.probing = False
        self.probe_seq = self.seq
        for m in self.mods:  # the probe is over: only the run's commands are owed from now on
            m.owed.clear()
            m.owed_since = None

    def _probe(self) -> None:
        t_end = time.monotonic() + self.check_timeout_s
        t_next, rounds = 0.0, 0
        while True:
            now = time.monotonic()
            pending = [m for m in self.mods if not m.answered]
            if not pending:
                return
            if now >= t_next:
                if now >= t_end:
                    break
                self._send_all(None, pending)
                if rounds >= 1:
                    self._legacy_probe(pending)
                rounds += 1
                t_next = now + protocol.PROBE_INTERVAL_S
            else:
                self._drain()
            if self.probe_error and (self.probe_rank == 0
                                     or all(m.answered or m.refused for m in self.mods)):
                raise ValueError(f"driver {self.url}: {self.probe_error}")
            time.sleep(0.002)
        if self.probe_error:
            raise ValueError(f"driver {self.url}: {self.probe_error}")
        names = ", ".join(m.name for m in self.mods if not m.answered)
        why = f": {self.last_error}" if self.last_error else ""
        busy = [m for m in self.mods if m.busy]
        if busy:
            why = f" ({busy[0].name} answered SESSION_BUSY: another PC drives it){why}"
        raise ValueError(f"driver {self.url}: no device answered within "
                         f"{self.check_timeout_s:g} s ({names}){why}")

    def _legacy_probe(self, pending: list[_ModuleState]) -> None:
        """Version-1 ALL_OFFs (seqs r + j 2^30, so one is newer than any v1 device's last)."""
        r = protocol.new_id()
        for li, link in enumerate(self.links):
            on_link = [m for m in self.mods if m.spec.link == li]
            if not any(m in pending for m in on_link):
                continue
            ks = {sum(len(m.spec.coils) for m in on_link), len(on_link[0].spec.coils)}
            for k in sorted(ks):
                for j in range(4):
                    frame = protocol.encode_v1_command((r + j * (1 << 30)) & _U32, k,
                                                       self.session, all_off=True)
                    self._write(link, frame)

    def send(self, activations: np.ndarray) -> None:
        """Command activations (K,): NaN -> 0, clipped to [0, 1], 16-bit codes, per module.

        After a fault (a module rebooted, an ERROR mid-run) every command is ALL_OFF.
        """
        u = np.asarray(activations, dtype=float).ravel()
        if u.size != self.n_coils:
            self._emergency_off()
            raise ValueError(f"driver {self.url}: {u.size} activations for {self.n_coils} coils")
        self._send_all(None if self.fatal else u, self.mods)

    def all_off(self) -> None:
        """ALL_OFF to every module (works in any state; errors are recorded, not raised)."""
        self._send_all(None, self.mods)

    def _emergency_off(self) -> None:
        try:
            self._send_all(None, self.mods)
        except Exception:  # an error path: the device's watchdog is the last resort
            pass

    def _write(self, link: Link, frame: bytes) -> bool:
        try:
            return link.write(frame)
        except OSError as exc:
            self.last_error = link.last_error = str(exc)
            return False

    def _send_all(self, u: np.ndarray | None, mods: list[_ModuleState]) -> None:
        """One COMMAND (ALL_OFF when ``u`` is None) to each of ``mods`` with the next seq."""
        if self._closed:
            return
        self.seq = (self.seq + 1) & _U32
        if self.seq == 0:
            self.seq = 1
        now = time.monotonic()
        host = protocol.us(now) & _U32
        for m in mods:
            codes = self._zeros[id(m)] if u is None else (u if m.whole else u[m.coils])
            frame = protocol.encode_command(self.seq, codes, host, u is None, self.session,
                                            m.spec.module_id)
            ok = self._write(m.link, frame)
            m.sent_command(self.seq, now, host)
            if ok:
                m.sent += 1
            else:
                m.dropped += 1
                if m.link.last_error:
                    self.last_error = m.link.last_error
        self._drain()

    # -- replies ---------------------------------------------------------------------------
    def _drain(self) -> None:
        for li, link in enumerate(self.links):
            try:
                frames = link.read()
            except OSError as exc:
                self.last_error = str(exc)
                continue
            if link.last_error:
                self.last_error = link.last_error
            for data, t in frames:
                self._handle(li, data, t)

    def _handle(self, li: int, data: bytes, arrival: float) -> None:
        try:
            msg = protocol.decode(data)
        except protocol.ProtocolError as exc:
            if exc.version == protocol.LEGACY_VERSION and self.probing:
                try:
                    protocol.decode_v1(data)
                except protocol.ProtocolError:
                    pass
                else:
                    where = f"endpoint {self.links[li].url}: " if len(self.links) > 1 else ""
                    self.probe_error = (
                        f"{where}the device speaks protocol version "
                        f"{protocol.LEGACY_VERSION}, this PC speaks version {protocol.VERSION} "
                        "(it answered the version-1 probe; update the module firmware to "
                        "docs/protocol.md)")
            self.frames_rejected += 1
            return
        if isinstance(msg, protocol.ErrorMsg):
            self._on_error(li, msg)
        elif isinstance(msg, protocol.AckMsg):
            self._on_ack(li, msg, arrival)
        else:
            self.frames_rejected += 1

    def _on_error(self, li: int, err: protocol.ErrorMsg) -> None:
        self.errors_received += 1
        if err.echo_version == protocol.LEGACY_VERSION:
            return  # a v2 device refusing our legacy probe: it answers the v2 probe too
        if err.echo_session != self.session:
            self.errors_foreign += 1  # about another session's frame (an earlier run's)
            return
        n_sent = {m.spec.module_id: len(m.spec.coils) for m in self.mods if m.spec.link == li}
        where = f"endpoint {self.links[li].url}: " if len(self.links) > 1 else ""
        text = _describe_error(err, where, n_sent)
        if self.probing:
            m = self._by_key.get((li, err.module))
            if err.reason == protocol.ERR_SESSION_BUSY and m is not None:
                m.busy += 1  # a previous run may have ended less than 50 ms ago
                if m.busy < BUSY_ROUNDS:
                    return
            if m is not None:
                m.refused = True
            # Every module's answer is awaited, and the most basic refusal is named,
            # whichever reply came first: the version, then the endpoint's module ids,
            # then a module's coil count (the error named does not depend on timing).
            rank = _PROBE_ERROR_RANK.get(err.reason, len(_PROBE_ERROR_RANK))
            if not self.probe_error or rank < self.probe_rank:
                self.probe_error, self.probe_rank = text, rank
        else:
            self._fault(text)

    def _on_ack(self, li: int, ack: protocol.AckMsg, arrival: float) -> None:
        m = self._by_key.get((li, ack.module))
        h = None if m is None or ack.session != self.session else m.history.get(ack.cmd_seq)
        if h is None or h[1] != ack.host_time_us:
            if m is not None:
                m.rejected += 1
            else:
                self.acks_unattributed += 1  # a module this driver does not address
            return
        if h[2]:
            m.duplicate += 1
            return
        h[2] = True
        rtt = arrival - h[0]
        m.acks += 1
        if len(m.rtts) < 1_000_000:
            m.rtts.append(rtt)
        if rtt <= ACK_TIMEOUT_S:
            m.in_time(ack.cmd_seq)
        else:
            m.late += 1
        m.answered = True
        m.rx_errors = ack.rx_errors
        if ack.status & protocol.STATUS_WATCHDOG_TRIPPED:
            m.watchdog_reports += 1
        if ack.status & protocol.STATUS_CURRENTS_VALID and ack.currents_a.size == len(m.coils):
            m.currents = ack.currents_a
            self._currents_dirty = True
        if m.boot_id is None:
            m.boot_id = ack.boot_id
        elif ack.boot_id != m.boot_id:
            self._fault(f"{m.name} rebooted mid-run (boot id 0x{m.boot_id:08x} -> "
                        f"0x{ack.boot_id:08x}): coils off for the rest of the run")
        elif (ack.status & protocol.STATUS_NEW_SESSION and not self.probing
              and protocol.seq_newer(ack.cmd_seq, self.probe_seq)):
            self._fault(f"{m.name} lost this run's session (it started it anew without a "
                        "reboot: another session held it in between): coils off")

    def _fault(self, text: str) -> None:
        """A fault that ends the run: latched, every later command is ALL_OFF."""
        if self.fatal:
            return
        self.fatal = text
        self._emergency_off()

    # -- health ----------------------------------------------------------------------------
    def status(self) -> DriverStatus:
        """Health (docs/protocol.md, 9): ok while every module's newest commands are answered
        within :data:`ACK_TIMEOUT_S` and nothing failed; ``last_ack_age_s`` is the longest
        time a command has waited for its ACK (0 when none is owed)."""
        self._drain()
        now = time.monotonic()
        worst, wait, never = None, 0.0, None
        sent = acked = 0
        for m in self.mods:
            sent += m.sent
            acked += m.acks
            if m.boot_id is None and never is None:
                never = m
            w = 0.0 if m.owed_since is None else now - m.owed_since
            if w > wait:
                worst, wait = m, w
        ok = not self.fatal and never is None and wait <= ACK_TIMEOUT_S
        if self.fatal:
            msg = self.fatal
        elif never is not None:
            msg = f"no acknowledgement yet from {never.name}"
        elif not ok:
            msg = (f"no acknowledgement from {worst.name} for {wait:.3f} s "
                   "(link down or device off?): all coils off")
        else:
            msg = "ok"
        if self.last_error and not ok:
            msg += f" (last error: {self.last_error})"
        if self._currents_dirty:  # rebuilt only when an ACK brought new currents
            cur = np.full(self.n_coils, np.nan)
            for m in self.mods:
                cur[m.coils] = m.currents
            self._currents = tuple(cur.tolist())
            self._currents_dirty = False
        return DriverStatus(ok=ok, sent=sent, acked=acked, last_ack_age_s=wait,
                            currents_a=self._currents, message=msg, fatal=bool(self.fatal))

    def stats(self) -> dict:
        """Counters and round-trip times for a run report (SI), in total and per module."""
        r = np.array([x for m in self.mods for x in m.rtts])
        tot = {k: sum(m.stats()[k] for m in self.mods) for k in (
            "commands_sent", "commands_dropped", "acks", "acks_late", "acks_duplicate",
            "acks_rejected", "device_watchdog_reports", "device_rx_errors")}
        tot["acks_rejected"] += self.acks_unattributed
        return {"driver": self.url, "protocol_version": protocol.VERSION,
                "session": f"0x{self.session:08x}", **tot, **_rtt_stats(r),
                "errors_received": self.errors_received, "errors_foreign": self.errors_foreign,
                "frames_rejected": self.frames_rejected, "fault": self.fatal or None,
                "modules": [m.stats() for m in self.mods]}

    def close(self) -> None:
        """ALL_OFF to every module, up to 20 ms for their ACKs, release the ports."""
        if self._closed:
            return
        try:
            self.all_off()
            last = self.seq
            t_end = time.monotonic() + CLOSE_WAIT_S
            while time.monotonic() < t_end:
                self._drain()
                if all(m.history.get(last, (0, 0, False))[2] for m in self.mods):
                    break
                time.sleep(0.001)
        finally:
            self._close_links()

    def _close_links(self) -> None:
        self._closed = True
        for link in self.links:
            try:
                link.close()
            except OSError:
                pass


def single_link_modules(n_coils: int, groups: list[list[int]] | None) -> list[ModuleSpec]:
    """Modules 0, 1, ... on link 0 with the coil ``groups`` (None: one module, every coil)."""
    groups = [list(range(n_coils))] if groups is None else groups
    return [ModuleSpec(0, i, tuple(g)) for i, g in enumerate(groups)]


class UdpDriver(ProtocolDriver):
    """The protocol over UDP to one endpoint (``udp://HOST:PORT``, ``twin://HOST:PORT``).

    ``modules`` lists the platform coils of module 0, 1, ... on this endpoint (default:
    one module, every coil); the other parameters are :class:`ProtocolDriver`'s.
    """

    def __init__(self, host: str, port: int, n_coils: int, url: str = "",
                 check: bool = True, check_timeout_s: float = 0.5,
                 modules: list[list[int]] | None = None) -> None:
        self._init_single(UdpLink(host, port, url), n_coils, check, check_timeout_s, modules)


class SerialDriver(ProtocolDriver):
    """The protocol on a serial line through pyserial: COBS frames, 0x00-delimited.

    ``serial:///dev/ttyUSB0?baud=921600``.  A 16-coil COMMAND is 56 bytes, 58 on
    the line (COBS overhead + delimiter), 580 bits with 8N1: at 270 Hz the line
    needs 157 kbit/s each way (an ACK with 16 currents, 66 bytes, 184 kbit/s);
    921600 baud leaves a factor of 5.  ``port`` is a device path or any pyserial URL
    (``loop://``); the other parameters are :class:`UdpDriver`'s.
    """

    def __init__(self, port: str, baud: int, n_coils: int, url: str = "",
                 check: bool = True, check_timeout_s: float = 0.5,
                 modules: list[list[int]] | None = None) -> None:
        self._init_single(SerialLink(port, baud, url), n_coils, check, check_timeout_s, modules)
