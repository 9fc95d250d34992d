"""The wire protocol (version 2): byte layouts against hand-built vectors, CRC, COBS, the
device side's rules (sessions, ALL_OFF, ERROR replies, modules, watchdog).

The expected frames are assembled here with ``struct`` from the tables of
docs/protocol.md and checked with a bitwise CRC-32 written from its
definition, so that neither the encoder nor zlib checks itself; every hex
example of the page is checked against its CRC and against the encoder.
"""

import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs

from magman import protocol as P
from magman.protocol_device import DeviceEndpoint

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
S = 0xA1B2C3D4  # the documented session
BOOT = 0x1D2C3B4A  # the documented boot id


def crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC from the definition: reflected poly 0xEDB88320, init/xorout 0xFFFFFFFF."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def hand_frame(mtype: int, flags: int, seq: int, payload: bytes, version: int = 2) -> bytes:
    body = bytes([0x4D, version, mtype, flags]) + struct.pack("<I", seq) + payload
    return body + struct.pack("<I", crc32_bitwise(body))


def hand_command(seq, codes, host=0, flags=0, session=S, module=0, version=2):
    payload = struct.pack("<IIBBH", session, host, module, 0, len(codes)) + \
        struct.pack(f"<{len(codes)}H", *codes)
    return hand_frame(0x01, flags, seq, payload, version)


def doc_examples() -> list[bytes]:
    return [bytes.fromhex(b) for b in re.findall(r"```\n([0-9a-f \n]+)```", DOC.read_text())]


def test_crc_check_value_and_agreement_with_the_definition():
    assert P.crc32(b"123456789") == 0xCBF43926 == crc32_bitwise(b"123456789")
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 64, 1000):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert P.crc32(data) == crc32_bitwise(data)


def test_every_documented_example_has_a_valid_crc_and_is_what_the_encoder_writes():
    ex = doc_examples()
    assert len(ex) == 10
    cmd, serial, cmd_m2, off, ack, err_v, err_k, pos, legacy, v1 = ex
    assert cobs.decode(serial[:-1]) == cmd and serial[-1] == 0
    for f in (cmd, cmd_m2, off, ack, err_v, err_k, pos, legacy, v1):
        assert struct.unpack("<I", f[-4:])[0] == crc32_bitwise(f[:-4])
    assert P.encode_command(1, [0.0, 0.5, 1.0, 0.25], 0x12345678, session=S) == cmd
    assert P.cobs_encode_frame(cmd) == serial
    assert P.encode_command(1, [0.0, 0.5, 1.0, 0.25], 0x12345678, session=S, module=2) == cmd_m2
    assert P.encode_command(2, [0.3, 0.0, 0.0, 0.0], 0x12345A00, all_off=True, session=S) == off
    assert P.encode_ack(7, 1, 0x12345678, P.STATUS_CURRENTS_VALID | P.STATUS_NEW_SESSION, 0,
                        [0.0, 0.21, 0.42, 0.105], session=S, boot_id=BOOT) == ack
    assert P.encode_error(1, P.ERR_BAD_VERSION, 0xFF, BOOT, 1, v1) == err_v
    assert P.encode_error(2, P.ERR_BAD_COIL_COUNT, 0, BOOT, 16, cmd) == err_k
    assert P.encode_positions(3, 1_000_000, 1_026_100, [[0.02, -0.015]]) == pos
    assert P.encode_v1_command(0x40000000, 4, S) == legacy
    # The documented device answers are what the device side sends.
    dev = DeviceEndpoint(16, boot_id=BOOT)
    assert dev.receive(v1, 0.0) == err_v
    assert dev.receive(cmd, 0.0) == err_k


def test_command_layout_from_the_table():
    # u = 0, 0.5, 1, 0.25 -> codes 0, round(32767.5) = 32768 (half to even), 65535, 16384
    expected = hand_command(1, [0, 32768, 65535, 16384], 0x12345678)
    assert expected == doc_examples()[0] and len(expected) == 24 + 2 * 4
    msg = P.decode(expected)
    assert isinstance(msg, P.CommandMsg) and msg.seq == 1 and not msg.all_off
    assert msg.codes.tolist() == [0, 32768, 65535, 16384]
    assert (msg.host_time_us, msg.session, msg.module) == (0x12345678, S, 0)


def test_all_off_sends_zero_codes_and_decodes_as_off():
    expected = hand_command(2, [0, 0, 0, 0], 0x12345A00, flags=0x01)
    assert P.encode_command(2, [0.3, 0.9, 0.0, 0.0], 0x12345A00, all_off=True,
                            session=S) == expected
    msg = P.decode(expected)
    assert msg.all_off and np.all(msg.activations == 0.0)


def test_ack_layout_with_currents():
    payload = struct.pack("<IIIIBBHH4h", S, 1, 0x12345678, BOOT, 3, 0x04, 9, 4, 0, 210, 420, 105)
    expected = hand_frame(0x02, 0, 7, payload)
    assert P.encode_ack(7, 1, 0x12345678, P.STATUS_CURRENTS_VALID, 9, [0.0, 0.21, 0.42, 0.105],
                        session=S, boot_id=BOOT, module=3) == expected
    msg = P.decode(expected)
    assert isinstance(msg, P.AckMsg) and (msg.cmd_seq, msg.session, msg.boot_id, msg.module,
                                          msg.rx_errors) == (1, S, BOOT, 3, 9)
    np.testing.assert_allclose(msg.currents_a, [0.0, 0.21, 0.42, 0.105])
    unknown = P.decode(P.encode_ack(1, 1, currents_a=[np.nan, 0.1]))
    assert math.isnan(unknown.currents_a[0]) and unknown.currents_a[1] == pytest.approx(0.1)


def test_error_is_decoded_whatever_its_version_byte():
    # A (future) version-5 device refusing our frame: the PC still reads why.
    rejected = P.encode_command(1, [0.5], session=S)
    payload = struct.pack("<BBBBII", 1, 0xFF, 5, 5, 77, 2) + rejected[:16]
    frame = hand_frame(0x08, 0, 1, payload, version=5)
    e = P.decode(frame)
    assert isinstance(e, P.ErrorMsg) and e.reason_name == "BAD_VERSION"
    assert (e.version, e.version_min, e.version_max, e.detail) == (5, 5, 5, 2)
    assert e.echo_session == S and e.echo_version == 2
    assert len(frame) == P.ERROR_SIZE == 40


def test_positions_layout():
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


def test_reserved_fields_are_rejected():
    def recrc(b):
        return bytes(b[:-4]) + struct.pack("<I", P.crc32(bytes(b[:-4])))

    f = bytearray(P.encode_command(1, [0.5, 0.5], session=S))
    for off, val in ((3, 0x02), (17, 1)):
        g = bytearray(f)
        g[off] = val
        with pytest.raises(P.ProtocolError, match="reserved"):
            P.decode(recrc(g))
    a = bytearray(P.encode_ack(1, 1))
    a[25] = 0x10
    with pytest.raises(P.ProtocolError, match="reserved"):
        P.decode(recrc(a))
    p = bytearray(P.encode_positions(1, 0, 0, [[0.0, 0.0]]))
    p[26] = 1
    with pytest.raises(P.ProtocolError, match="reserved"):
        P.decode(recrc(p))


def test_quantise_makes_any_input_a_valid_activation():
    q = P.quantise([np.nan, -1.0, 0.0, 1e-6, 0.5, 1.0, 2.0, np.inf, -np.inf])
    assert q.dtype == np.dtype("<u2")
    # NaN and +-inf are not activations: 0 (off) is the safe reading of all three.
    assert q.tolist() == [0, 0, 0, 0, 32768, 65535, 65535, 0, 0]
    u = np.linspace(0, 1, 1001)
    # Quantisation error at most half a code.
    assert np.max(np.abs(P.dequantise(P.quantise(u)) - u)) <= 0.5 / 65535 + 1e-15


def test_every_single_bit_flip_and_truncation_is_rejected():
    frame = P.encode_command(5, np.linspace(0, 1, 16), 1234, session=S)
    # CRC-32 detects every error burst of length <= 32, in particular every single-bit error.
    for i in range(len(frame) * 8):
        bad = bytearray(frame)
        bad[i // 8] ^= 1 << (i % 8)
        with pytest.raises(P.ProtocolError):
            P.decode(bytes(bad))
    for n in range(len(frame)):
        with pytest.raises(P.ProtocolError):
            P.decode(frame[:n])


def test_fuzzed_frames_never_crash_the_decoder_or_the_device():
    rng = np.random.default_rng(2)
    dev = DeviceEndpoint([4, 4])
    n_valid = 0
    for _ in range(3000):
        n = int(rng.integers(0, 80))
        body = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        if rng.random() < 0.7 and n >= 8:  # plausible header, valid CRC: reaches field checks
            body[0], body[1] = 0x4D, int(rng.integers(1, 3))
            body[2] = int(rng.integers(0, 9))
        frame = bytes(body) + struct.pack("<I", P.crc32(bytes(body)))
        try:
            P.decode(frame)
            n_valid += 1
        except P.ProtocolError:
            pass
        reply = dev.receive(frame, 0.0)
        if reply is not None:
            assert isinstance(P.decode(reply), P.AckMsg | P.ErrorMsg)
        assert np.all((dev.activations >= 0) & (dev.activations <= 1))
    assert n_valid < 3000  # most are rejected; none raised anything else


def test_other_versions_and_types_are_rejected_by_name():
    def recrc(b):
        return bytes(b[:-4]) + struct.pack("<I", P.crc32(bytes(b[:-4])))

    frame = bytearray(P.encode_command(1, [0.1], session=S))
    frame[1] = 1
    with pytest.raises(P.ProtocolError, match="version 1") as exc:
        P.decode(recrc(frame))
    assert exc.value.version == 1
    frame[1], frame[2] = 2, 0x09
    with pytest.raises(P.ProtocolError, match="type 0x09"):
        P.decode(recrc(frame))


def test_cobs_stream_splits_frames_across_any_chunking_and_resynchronises():
    frames = [P.encode_command(k, np.full(16, k / 10), k, session=S) for k in range(1, 6)]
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
    assert not P.seq_newer(5 + 2**31, 5) and not P.seq_newer(5, 5 + 2**31)


def test_legacy_probe_seqs_reach_any_v1_device_state():
    # Four seqs 2^30 apart: whatever a v1 device applied last, one of them is newer.
    rng = np.random.default_rng(4)
    for last in [0, 1, 2**31, 2**31 - 1, 0xFFFFFFFF, *rng.integers(0, 2**32, 200).tolist()]:
        r = int(rng.integers(0, 2**32))
        assert any(P.seq_newer((r + j * 2**30) & 0xFFFFFFFF, int(last)) for j in range(4))


# -- the device side --------------------------------------------------------------------------

def cmd(seq, u, all_off=False, session=S, module=0, host=0):
    return P.encode_command(seq, u, host, all_off, session, module)


def reply(dev, frame, now):
    r = dev.receive(frame, now)
    return None if r is None else P.decode(r)


def test_device_applies_holds_and_acknowledges():
    d = DeviceEndpoint(4, i_max_a=0.42, boot_id=BOOT)
    ack = reply(d, cmd(1, [0.0, 0.5, 1.0, 0.25], host=99), 0.0)
    assert (ack.cmd_seq, ack.session, ack.host_time_us, ack.boot_id) == (1, S, 99, BOOT)
    assert ack.status & P.STATUS_CURRENTS_VALID and ack.status & P.STATUS_NEW_SESSION
    np.testing.assert_allclose(ack.currents_a, [0, 0.21, 0.42, 0.105], atol=0.5e-3)
    assert d.outputs_on
    assert not d.check_watchdog(0.0499)
    assert d.activations[2] == 1.0  # held
    ack2 = reply(d, cmd(2, [0.1] * 4), 0.01)
    assert ack2.seq == ack.seq + 1 and not ack2.status & P.STATUS_NEW_SESSION


def test_device_watchdog_switches_off_after_50ms_of_silence():
    d = DeviceEndpoint(2)
    d.receive(cmd(1, [0.3, 0.3]), 1.0)
    assert d.watchdog_deadline_s == pytest.approx(1.05)
    assert not d.check_watchdog(1.0 + 0.0499)
    assert d.check_watchdog(1.0 + 0.0503)
    assert not d.outputs_on and np.all(d.activations == 0)
    assert d.watchdog_trips == 1
    assert d.max_silence_to_all_off_s == pytest.approx(0.0503)
    assert not d.check_watchdog(2.0)  # stays off, trips once
    ack = reply(d, cmd(2, [0.1, 0.0]), 2.0)
    assert ack.status & P.STATUS_WATCHDOG_TRIPPED and d.outputs_on


def test_device_drops_stale_within_a_session_and_counts_gaps():
    d = DeviceEndpoint(2)
    d.receive(cmd(10, [0.1, 0.1]), 0.0)
    assert d.receive(cmd(10, [0.9, 0.9]), 0.001) is None  # duplicate
    assert d.receive(cmd(8, [0.9, 0.9]), 0.002) is None  # reordered
    assert d.activations[0] == pytest.approx(0.1, abs=1e-4)
    d.receive(cmd(14, [0.2, 0.2]), 0.003)  # 11, 12, 13 lost
    assert d.command_seq_gaps == 3 and d.commands_stale == 2 and d.commands_received == 2
    # Stale frames do not feed the watchdog.
    d.receive(cmd(14, [0.2, 0.2]), 0.04)
    assert d.check_watchdog(0.0531)


def test_a_second_run_is_a_new_session_whatever_its_seq():
    # The v1 bug: a device that stayed powered dropped the next run's seq 1..N as stale.
    d = DeviceEndpoint(2)
    for q in range(1, 1001):
        d.receive(cmd(q, [0.2, 0.2]), q / 270)
    d.receive(cmd(1001, [0, 0], all_off=True), 1001 / 270)
    t = 1001 / 270 + 2.0  # the next run, two seconds later, with another session id
    ack = reply(d, cmd(1, [0.0, 0.0], all_off=True, session=0x1234), t)
    assert isinstance(ack, P.AckMsg) and ack.status & P.STATUS_NEW_SESSION
    ack = reply(d, cmd(2, [0.7, 0.0], session=0x1234), t + 0.004)
    assert isinstance(ack, P.AckMsg) and d.activations[0] == pytest.approx(0.7, abs=1e-4)
    assert d.commands_stale == 0 and d.sessions == 2
    # Within the new session, duplicates and reordering are dropped again.
    assert d.receive(cmd(2, [0.9, 0.9], session=0x1234), t + 0.005) is None
    assert d.receive(cmd(1, [0.9, 0.9], session=0x1234), t + 0.006) is None
    assert d.commands_stale == 2


def test_a_live_session_is_not_taken_over_but_any_all_off_stops_the_coils():
    d = DeviceEndpoint(2)
    d.receive(cmd(5, [0.5, 0.5]), 0.0)
    e = reply(d, cmd(1, [0.9, 0.9], session=0x77), 0.01)  # another PC, 10 ms later
    assert isinstance(e, P.ErrorMsg) and e.reason == P.ERR_SESSION_BUSY and e.detail == S
    assert d.activations[0] == pytest.approx(0.5, abs=1e-4)  # not applied
    e = reply(d, cmd(2, [0, 0], all_off=True, session=0x77), 0.02)
    assert isinstance(e, P.ErrorMsg) and e.reason == P.ERR_SESSION_BUSY
    assert not d.outputs_on  # its ALL_OFF switched off nonetheless
    assert isinstance(reply(d, cmd(6, [0.4, 0.4]), 0.03), P.AckMsg)  # the owner goes on
    # A refused frame does not keep the session alive, and the owner's silence frees it.
    assert isinstance(reply(d, cmd(3, [0.1, 0.1], session=0x77), 0.03 + P.SESSION_IDLE_S),
                      P.AckMsg)


def test_all_off_is_applied_whatever_its_seq():
    d = DeviceEndpoint(2)
    d.receive(cmd(100, [0.5, 0.5]), 0.0)
    ack = reply(d, cmd(50, [0, 0], all_off=True), 0.001)  # "old" seq
    assert isinstance(ack, P.AckMsg) and ack.cmd_seq == 50 and not d.outputs_on
    assert ack.status & P.STATUS_OUTPUTS_OFF
    assert d.receive(cmd(99, [0.5, 0.5]), 0.002) is None  # the seq state is unchanged
    assert isinstance(reply(d, cmd(101, [0.5, 0.5]), 0.003), P.AckMsg)


def test_a_version_1_all_off_stops_a_version_2_device_and_is_answered_by_name():
    d = DeviceEndpoint([2, 2])
    d.receive(cmd(1, [0.5, 0.5], module=0), 0.0)
    d.receive(cmd(1, [0.5, 0.5], module=1), 0.0)
    e = reply(d, P.encode_v1_command(7, 4, 0, all_off=True), 0.001)
    assert not d.outputs_on  # every module of the endpoint
    assert isinstance(e, P.ErrorMsg) and e.reason == P.ERR_BAD_VERSION and e.detail == 1
    assert (e.version_min, e.version_max, e.module) == (2, 2, P.MODULE_ENDPOINT)


@pytest.mark.parametrize("mutate, reason, detail", [
    (lambda f: f.__setitem__(2, 0x02), P.ERR_BAD_TYPE, 2),
    (lambda f: f.__setitem__(16, 5), P.ERR_BAD_MODULE, 2),
    (lambda f: f.__setitem__(3, 0x80), P.ERR_BAD_FIELD, 3),
    (lambda f: f.__setitem__(17, 1), P.ERR_BAD_FIELD, 17),
    (lambda f: f.__setitem__(slice(8, 12), bytes(4)), P.ERR_BAD_FIELD, 8),
])
def test_rejected_frames_get_an_error_with_reason_and_detail(mutate, reason, detail):
    d = DeviceEndpoint([4, 4], boot_id=BOOT)
    f = bytearray(cmd(1, [0.5] * 4))
    mutate(f)
    frame = bytes(f[:-4]) + struct.pack("<I", P.crc32(bytes(f[:-4])))
    e = reply(d, frame, 0.0)
    assert isinstance(e, P.ErrorMsg) and (e.reason, e.detail) == (reason, detail)
    assert e.echo == frame[:16] and e.boot_id == BOOT
    assert d.rx_errors == 1 and not d.outputs_on and d.commands_received == 0


def test_bad_length_and_coil_count_name_the_numbers():
    d = DeviceEndpoint([4, 8])
    e = reply(d, cmd(1, [0.5] * 4, module=1), 0.0)
    assert e.reason == P.ERR_BAD_COIL_COUNT and e.detail == 8 and e.module == 1
    f = cmd(1, [0.5] * 4)
    body = f[:-4] + b"\x00\x00"  # two bytes too many
    e = reply(d, body + struct.pack("<I", P.crc32(body)), 0.0)
    assert e.reason == P.ERR_BAD_LENGTH and e.detail == len(f) + 2


def test_noise_and_errors_get_no_answer():
    d = DeviceEndpoint(2)
    assert d.receive(b"\x00" * 20, 0.0) is None
    bad = bytearray(cmd(1, [0.5, 0.5]))
    bad[-1] ^= 1
    assert d.receive(bytes(bad), 0.0) is None
    err = P.encode_error(1, P.ERR_BAD_TYPE, 0, 1, 2, b"")
    assert d.receive(err, 0.0) is None  # no error loops between two devices
    assert d.rx_errors == 3 and d.errors_sent == 0


def test_modules_have_their_own_coils_sessions_acks_and_watchdogs():
    d = DeviceEndpoint([2, 3])
    a0 = reply(d, cmd(1, [0.1, 0.2], module=0), 0.0)
    a1 = reply(d, cmd(1, [0.3, 0.4, 0.5], module=1), 0.0)
    assert (a0.module, a1.module) == (0, 1) and a0.seq == a1.seq == 1
    np.testing.assert_allclose(d.activations, [0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-4)
    d.receive(cmd(2, [0.3, 0.4, 0.5], module=1), 0.03)  # module 0 stays silent
    assert d.check_watchdog(0.0501)
    np.testing.assert_allclose(d.activations, [0, 0, 0.3, 0.4, 0.5], atol=1e-4)
    d.receive(cmd(2, [0, 0], all_off=True, module=0), 0.06)
    assert d.modules[1].outputs_on  # an ALL_OFF to module 0 leaves module 1 alone
    assert d.watchdog_deadline_s == pytest.approx(0.08)


def test_a_reboot_is_a_new_boot_id_and_a_new_session():
    before = DeviceEndpoint(2)
    a = reply(before, cmd(1, [0.5, 0.5]), 0.0)
    after = DeviceEndpoint(2)  # the same board after a power cycle
    b = reply(after, cmd(2, [0.5, 0.5]), 0.1)
    assert a.boot_id != b.boot_id and a.boot_id and b.boot_id
    assert b.status & P.STATUS_NEW_SESSION and b.seq == 1


def test_a_command_for_exactly_max_coils_is_sent_and_none_or_one_more_is_refused():
    # "a module has 1..MAX_COILS coils": both ends are valid commands.
    for n in (1, P.MAX_COILS):
        u = np.linspace(0.0, 1.0, n)
        msg = P.decode(P.encode_command(7, u))
        assert np.array_equal(msg.codes, P.quantise(u))
    for n in (0, P.MAX_COILS + 1):
        with pytest.raises(P.ProtocolError, match=str(P.MAX_COILS)):
            P.encode_command(7, np.zeros(n))


def test_command_module_ids_and_session_ids_at_their_limits():
    # module ids 0..MAX_MODULES-1 and session ids 1..2^32-1 (non-zero u32) are valid;
    # one past either end is refused with the valid range in the message.
    u = [0.25, 0.5]
    for module in (0, P.MAX_MODULES - 1):
        assert P.decode(P.encode_command(3, u, module=module)).module == module
    with pytest.raises(P.ProtocolError, match=rf"0\.\.{P.MAX_MODULES - 1}\b"):
        P.encode_command(3, u, module=P.MAX_MODULES)
    for session in (1, 0xFFFFFFFF):
        assert P.decode(P.encode_command(3, u, session=session)).session == session
    for session in (0, 0x100000000):
        with pytest.raises(P.ProtocolError, match="session"):
            P.encode_command(3, u, session=session)
