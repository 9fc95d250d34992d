"""Coil drivers: sanitised activations on the wire, acknowledgements, URLs, missing devices.

The device at the other end is :class:`magman.protocol.DeviceEndpoint` served
on a real UDP socket or on the master side of a pseudo-terminal pair.
"""

import os
import socket
import threading
import time

import numpy as np
import pytest

from magman import protocol as P
from magman.drivers import open_driver
from magman.drivers.link import SerialDriver, UdpDriver
from magman.drivers.null import NullDriver

BAD = np.array([np.nan, -0.5, 0.25, 1.5, np.inf, 0.0, 1.0, 0.5])
SANE = np.array([0.0, 0.0, 0.25, 1.0, 0.0, 0.0, 1.0, 0.5])


class UdpDevice:
    """A DeviceEndpoint on a loopback UDP port, answering on its own thread."""

    def __init__(self, n_coils):
        self.dev = P.DeviceEndpoint(n_coils)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.applied = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop:
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            ack = self.dev.receive(data, time.monotonic())
            if ack is not None:
                self.applied.append(self.dev.activations.copy())
                self.sock.sendto(ack, addr)

    def close(self):
        self.stop = True
        self.thread.join(1)
        self.sock.close()


@pytest.fixture
def udp_device():
    d = UdpDevice(8)
    yield d
    d.close()


def wait_for(cond, timeout=2.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.002)
    return False


def test_null_driver_sanitises_and_quantises():
    d = NullDriver(8)
    d.send(BAD)
    assert np.all(np.isfinite(d.last)) and np.all((d.last >= 0) & (d.last <= 1))
    np.testing.assert_allclose(d.last, SANE, atol=0.5 / 65535)
    d.all_off()
    assert np.all(d.last == 0) and d.all_offs == 1
    with pytest.raises(ValueError, match="3 activations for 8 coils"):
        d.send(np.zeros(3))


def test_udp_driver_round_trip(udp_device):
    with UdpDriver("127.0.0.1", udp_device.port, 8) as drv:  # configure: ALL_OFF + ACK
        assert drv.acked == 1
        drv.send(BAD)
        assert wait_for(lambda: len(udp_device.applied) >= 2)
        np.testing.assert_allclose(udp_device.applied[-1], SANE, atol=0.5 / 65535)
        assert wait_for(lambda: (drv.status(), drv.acked >= 2)[1])
        st = drv.status()
        assert st.ok and st.sent == 2 and st.acked == 2
        # currents = u * i_max, in mA on the wire
        np.testing.assert_allclose(st.currents_a, SANE * 0.42, atol=0.6e-3)
    # close() sent ALL_OFF: the device is off and counted it.
    assert wait_for(lambda: udp_device.dev.all_off_commands == 2)
    assert not udp_device.dev.outputs_on
    assert udp_device.dev.command_seq_gaps == 0 and udp_device.dev.commands_received == 3


def test_udp_driver_without_a_device_is_a_clear_error():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    drv = UdpDriver("127.0.0.1", port, 8, check_timeout_s=0.2)
    with pytest.raises(ValueError, match=f"udp://127.0.0.1:{port}: no device answered"):
        drv.configure()


def test_udp_driver_never_raises_on_a_dead_link():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    drv = UdpDriver("127.0.0.1", port, 8, check=False)
    for _ in range(5):
        drv.send(np.full(8, 0.5))  # ICMP "port unreachable" comes back; must not raise
    drv.all_off()
    st = drv.status()
    assert not st.ok and st.acked == 0 and "no acknowledgement" in st.message
    drv.close()


def serial_device(master_fd, dev, stop):
    """The device side on the pty master: COBS frames in, COBS ACKs out."""
    stream = P.CobsStream()
    os.set_blocking(master_fd, False)
    while not stop.is_set():
        try:
            data = os.read(master_fd, 4096)
        except BlockingIOError:
            time.sleep(0.001)
            continue
        except OSError:
            return
        for frame in stream.feed(data):
            ack = dev.receive(frame, time.monotonic())
            if ack is not None:
                os.write(master_fd, P.cobs_encode_frame(ack))


def test_serial_driver_over_a_pty_pair():
    pytest.importorskip("serial")
    master, slave = os.openpty()
    path = os.ttyname(slave)
    dev = P.DeviceEndpoint(8)
    stop = threading.Event()
    th = threading.Thread(target=serial_device, args=(master, dev, stop), daemon=True)
    th.start()
    try:
        drv = open_driver(f"serial://{path}?baud=921600", 8)
        assert isinstance(drv, SerialDriver)
        with drv:
            assert drv.acked == 1
            for k in range(20):
                drv.send(np.full(8, k / 19))
            assert wait_for(lambda: dev.commands_received == 21)
            np.testing.assert_allclose(dev.activations, np.ones(8))
            assert wait_for(lambda: (drv.status(), drv.acked == 21)[1])
        assert wait_for(lambda: not dev.outputs_on)
        assert dev.command_seq_gaps == 0 and dev.rx_errors == 0
    finally:
        stop.set()
        th.join(1)
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("url, needle", [
    ("foo://x", "unknown driver URL scheme 'foo'"),
    ("/dev/ttyUSB0", "unknown driver URL scheme"),
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("twin://127.0.0.1:99999", "expected twin://HOST:PORT"),
    ("udp://127.0.0.1:7000?speed=3", "unknown option 'speed'"),
    ("serial:///dev/ttyS0?baud=fast", "baud must be an integer"),
    ("serial:///dev/ttyS0?baud=-1", "baud must be positive"),
    ("serial:///dev/no-such-tty", "cannot open '/dev/no-such-tty'"),
    ("null://?x=1", "unknown option 'x'"),
    ("udp://127.0.0.1:7000?check=maybe", "check must be 0 or 1"),
])
def test_bad_driver_urls(url, needle):
    with pytest.raises(ValueError, match=needle.replace("?", r"\?")):
        open_driver(url, 16)


def test_driver_factory_kinds():
    assert isinstance(open_driver("null://", 16), NullDriver)
    d = open_driver("twin://127.0.0.1:7000?check=0", 16)
    assert isinstance(d, UdpDriver) and not d.check
    d.close()
