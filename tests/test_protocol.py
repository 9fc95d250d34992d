"""The wire protocol: byte layouts against hand-built vectors, CRC, COBS, the device side.

The expected frames are assembled here with ``struct`` from the tables of
docs/protocol.md and checked with a bitwise CRC-32 written from its
definition, so that neither the encoder nor zlib checks itself.
"""

import math
import struct

import numpy as np
import pytest

from magman import protocol as P


def crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC from the definition: reflected poly 0xEDB88320, init/xorout 0xFFFFFFFF."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def hand_frame(mtype: int, flags: int, seq: int, payload: bytes) -> bytes:
    body = bytes([0x4D, 0x01, mtype, flags]) + struct.pack("<I", seq) + payload
    return body + struct.pack("<I", crc32_bitwise(body))


def test_crc_check_value_and_agreement_with_the_definition():
    assert P.crc32(b"123456789") == 0xCBF43926 == crc32_bitwise(b"123456789")
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 64, 1000):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert P.crc32(data) == crc32_bitwise(data)


def test_command_vector_matches_the_documented_bytes():
    # u = 0, 0.5, 1, 0.25 -> codes 0, round(32767.5) = 32768 (half to even), 65535, 16384
    payload = struct.pack("<IH4H", 0x12345678, 4, 0, 32768, 65535, 16384)
    expected = hand_frame(0x01, 0, 1, payload)
    doc = bytes.fromhex("4d 01 01 00 01 00 00 00 78 56 34 12 04 00 00 00 00 80 ff ff 00 40 "
                        "14 1b e2 ba")
    assert expected == doc
    assert P.encode_command(1, [0.0, 0.5, 1.0, 0.25], host_time_us=0x12345678) == expected
    msg = P.decode(expected)
    assert isinstance(msg, P.CommandMsg) and msg.seq == 1 and not msg.all_off
    assert msg.codes.tolist() == [0, 32768, 65535, 16384]
    assert msg.host_time_us == 0x12345678


def test_all_off_vector():
    payload = struct.pack("<IH4H", 0x12345A00, 4, 0, 0, 0, 0)
    expected = hand_frame(0x01, 0x01, 2, payload)
    assert expected == bytes.fromhex("4d 01 01 01 02 00 00 00 00 5a 34 12 04 00 00 00 00 00 "
                                     "00 00 00 00 b8 91 ad 63")
    assert P.encode_command(2, [0.3, 0.0, 0.0, 0.0], 0x12345A00, all_off=True)[:12] == \
        expected[:12]
    msg = P.decode(expected)
    assert msg.all_off and np.all(msg.activations == 0.0)


def test_ack_vector_with_currents():
    payload = struct.pack("<IIBBHH4h", 1, 0x12345678, 0x04, 0, 0, 4, 0, 210, 420, 105)
    expected = hand_frame(0x02, 0, 7, payload)
    assert P.encode_ack(7, 1, 0x12345678, P.STATUS_CURRENTS_VALID, 0,
                        [0.0, 0.21, 0.42, 0.105]) == expected
    msg = P.decode(expected)
    assert isinstance(msg, P.AckMsg) and msg.cmd_seq == 1
    np.testing.assert_allclose(msg.currents_a, [0.0, 0.21, 0.42, 0.105])
    unknown = P.decode(P.encode_ack(1, 1, currents_a=[np.nan, 0.1]))
    assert math.isnan(unknown.currents_a[0]) and unknown.currents_a[1] == pytest.approx(0.1)


def test_positions_vector():
    payload = struct.pack("<QQB3x2f", 1_000_000, 1_026_100, 1, 0.02, -0.015)
    expected = hand_frame(0x03, 0, 3, payload)
    assert P.encode_positions(3, 1_000_000, 1_026_100, [[0.02, -0.015]]) == expected
    msg = P.decode(expected)
    assert msg.capture_us == 1_000_000 and msg.send_us == 1_026_100
    np.testing.assert_allclose(msg.positions_m, [[0.02, -0.015]], rtol=1e-7)  # float32


def test_image_round_trip():
    img = np.random.default_rng(1).integers(0, 256, (6, 5, 3), dtype=np.uint8)
    msg = P.decode(P.encode_image(9, 10, 20, img))
    assert isinstance(msg, P.ImageMsg) and np.array_equal(msg.image, img)
    grey = P.decode(P.encode_image(9, 10, 20, img[:, :, 0]))
    assert np.array_equal(grey.image, img[:, :, 0])


def test_quantise_makes_any_input_a_valid_activation():
    q = P.quantise([np.nan, -1.0, 0.0, 1e-6, 0.5, 1.0, 2.0, np.inf, -np.inf])
    assert q.dtype == np.dtype("<u2")
    # NaN and +-inf are not activations: 0 (off) is the safe reading of all three.
    assert q.tolist() == [0, 0, 0, 0, 32768, 65535, 65535, 0, 0]
    u = np.linspace(0, 1, 1001)
    # Quantisation error at most half a code.
    assert np.max(np.abs(P.dequantise(P.quantise(u)) - u)) <= 0.5 / 65535 + 1e-15


def test_every_single_bit_flip_and_truncation_is_rejected():
    frame = P.encode_command(5, np.linspace(0, 1, 16), 1234)
    # CRC-32 detects every error burst of length <= 32, in particular every single-bit error.
    for i in range(len(frame) * 8):
        bad = bytearray(frame)
        bad[i // 8] ^= 1 << (i % 8)
        with pytest.raises(P.ProtocolError):
            P.decode(bytes(bad))
    for n in range(len(frame)):
        with pytest.raises(P.ProtocolError):
            P.decode(frame[:n])


def test_fuzzed_frames_never_crash_the_decoder():
    rng = np.random.default_rng(2)
    n_valid = 0
    for _ in range(3000):
        n = int(rng.integers(0, 80))
        body = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        if rng.random() < 0.7 and n >= 8:  # plausible header, valid CRC: reaches field checks
            body[0], body[1] = 0x4D, 0x01
            body[2] = int(rng.integers(0, 6))
        frame = bytes(body) + struct.pack("<I", P.crc32(bytes(body)))
        try:
            P.decode(frame)
            n_valid += 1
        except P.ProtocolError:
            pass
    assert n_valid < 3000  # most are rejected; none raised anything else


def test_wrong_version_and_type_are_rejected_by_name():
    frame = bytearray(P.encode_command(1, [0.1]))
    frame[1] = 2
    body = bytes(frame[:-4])
    with pytest.raises(P.ProtocolError, match="version 2"):
        P.decode(body + struct.pack("<I", P.crc32(body)))
    frame[1], frame[2] = 1, 0x09
    body = bytes(frame[:-4])
    with pytest.raises(P.ProtocolError, match="type 0x09"):
        P.decode(body + struct.pack("<I", P.crc32(body)))


def test_cobs_stream_splits_frames_across_any_chunking_and_resynchronises():
    frames = [P.encode_command(k, np.full(16, k / 10), k) for k in range(1, 6)]
    wire = b"".join(P.cobs_encode_frame(f) for f in frames)
    assert b"\x00" not in P.cobs_encode_frame(frames[0])[:-1]
    rng = np.random.default_rng(3)
    for _ in range(20):
        cuts = np.sort(rng.integers(0, len(wire), 6))
        s = P.CobsStream()
        got = []
        for a, b in zip([0, *cuts], [*cuts, len(wire)], strict=True):
            got += s.feed(wire[a:b])
        assert got == frames
    # Garbage before and between frames: lost bytes, then every later frame again.
    s = P.CobsStream()
    got = s.feed(b"\x13\x37garbage" + wire[5:] + b"\xff\xfe\x00" + wire)
    decoded = []
    for g in got:
        try:
            decoded.append(P.decode(g).seq)
        except P.ProtocolError:
            pass
    assert decoded[-5:] == [1, 2, 3, 4, 5]


def test_sequence_arithmetic_wraps():
    assert P.seq_newer(1, 0) and not P.seq_newer(0, 1) and not P.seq_newer(5, 5)
    assert P.seq_newer(0, 0xFFFFFFFF) and P.seq_gap(0, 0xFFFFFFFF) == 0
    assert P.seq_gap(3, 0xFFFFFFFE) == 4


# -- the device side --------------------------------------------------------------------------

def cmd(seq, u, all_off=False):
    return P.encode_command(seq, u, 0, all_off)


def test_device_applies_holds_and_acknowledges():
    d = P.DeviceEndpoint(4, i_max_a=0.42)
    ack = P.decode(d.receive(cmd(1, [0.0, 0.5, 1.0, 0.25]), 0.0))
    assert ack.cmd_seq == 1 and ack.status & P.STATUS_CURRENTS_VALID
    np.testing.assert_allclose(ack.currents_a, [0, 0.21, 0.42, 0.105], atol=0.5e-3)
    assert d.outputs_on
    assert not d.check_watchdog(0.0499)
    assert d.activations[2] == 1.0  # held


def test_device_watchdog_switches_off_after_50ms_of_silence():
    d = P.DeviceEndpoint(2)
    d.receive(cmd(1, [0.3, 0.3]), 1.0)
    assert d.watchdog_deadline_s == pytest.approx(1.05)
    assert not d.check_watchdog(1.0 + 0.0499)
    assert d.check_watchdog(1.0 + 0.0503)
    assert not d.outputs_on and np.all(d.activations == 0)
    assert d.watchdog_trips == 1
    assert d.max_silence_to_all_off_s == pytest.approx(0.0503)
    assert not d.check_watchdog(2.0)  # stays off, trips once
    ack = P.decode(d.receive(cmd(2, [0.1, 0.0]), 2.0))
    assert ack.status & P.STATUS_WATCHDOG_TRIPPED and d.outputs_on


def test_device_drops_stale_counts_gaps_rejects_bad_frames():
    d = P.DeviceEndpoint(2)
    d.receive(cmd(10, [0.1, 0.1]), 0.0)
    assert d.receive(cmd(10, [0.9, 0.9]), 0.001) is None  # duplicate
    assert d.receive(cmd(8, [0.9, 0.9]), 0.002) is None  # reordered
    assert d.activations[0] == pytest.approx(0.1, abs=1e-4)
    d.receive(cmd(14, [0.2, 0.2]), 0.003)  # 11, 12, 13 lost
    assert d.command_seq_gaps == 3 and d.commands_stale == 2 and d.commands_received == 2
    assert d.receive(cmd(15, [0.2, 0.2, 0.2]), 0.004) is None  # wrong number of coils
    assert d.receive(b"\x00" * 20, 0.005) is None
    assert d.rx_errors == 2
    # Stale frames do not feed the watchdog.
    d.receive(cmd(14, [0.2, 0.2]), 0.04)
    assert d.check_watchdog(0.0531)


def test_device_all_off_command():
    d = P.DeviceEndpoint(2)
    d.receive(cmd(1, [0.5, 0.5]), 0.0)
    assert not d.last_all_off
    d.receive(cmd(2, [0.5, 0.5], all_off=True), 0.01)
    assert not d.outputs_on and d.all_off_commands == 1 and d.last_all_off
    assert d.max_silence_to_all_off_s == 0.0 and not d.check_watchdog(1.0)


def test_a_command_for_exactly_max_coils_is_sent_and_one_more_is_refused():
    # "at most MAX_COILS coils per command": the limit itself is a valid command.
    u = np.linspace(0.0, 1.0, P.MAX_COILS)
    msg = P.decode(P.encode_command(7, u))
    assert np.array_equal(msg.codes, P.quantise(u))
    with pytest.raises(P.ProtocolError, match=str(P.MAX_COILS)):
        P.encode_command(7, np.zeros(P.MAX_COILS + 1))
