"""UDP input source and state publisher over loopback: packets checked, counted, held."""

from __future__ import annotations

import hmac
import math
import socket
import struct
import time

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.realtime import (
    KEY_ENV,
    InputCodec,
    InputSender,
    PacketMac,
    StateReceiver,
    UdpInputSource,
    UdpStatePublisher,
    input_ranges,
    load_key,
    parse_address,
    state_names,
)
from surrosim.realtime.packets import HEADER, INPUT_MAGIC, layout_id

from .standins import KinematicCar, block_model

NAMES = KinematicCar.input_names
RANGES = tuple(KinematicCar.input_ranges[n] for n in NAMES)


def drain(src: UdpInputSource, expected: int, timeout: float = 2.0) -> np.ndarray:
    """Poll until ``expected`` packets have been received (loopback delivers at once)."""
    end = time.monotonic() + timeout
    u = src.poll(0)
    while src.counts.received < expected and time.monotonic() < end:
        time.sleep(0.001)
        u = src.poll(0)
    return u.copy()


@pytest.fixture
def link():
    src = UdpInputSource(("127.0.0.1", 0), NAMES, ranges=RANGES, max_age=1.0)
    snd = InputSender(src.address, NAMES)
    yield src, snd
    src.close()
    snd.close()


def test_good_packet_is_applied_and_held(link):
    src, snd = link
    assert np.array_equal(src.initial(), [0.0, 0.0, 0.0])
    snd.send([40.0, 10.0, -0.2])
    assert drain(src, 1).tolist() == [40.0, 10.0, -0.2]
    assert src.poll(1).tolist() == [40.0, 10.0, -0.2]  # no new packet: held
    assert src.counts.accepted == 1 and src.counts.dropped == 0


def test_newest_of_several_pending_packets_wins(link):
    src, snd = link
    for k in range(5):
        snd.send([float(k), 0.0, 0.0])
    assert drain(src, 5).tolist() == [4.0, 0.0, 0.0]
    assert src.counts.accepted == 5


def test_every_kind_of_bad_packet_is_counted_and_dropped(link):
    src, snd = link
    snd.send([20.0, 5.0, 0.1], seq=100)
    good = snd.packet([1.0, 1.0, 0.0], seq=200)
    other = InputCodec(("throttle", "brake", "steer"), [(-math.inf, math.inf)] * 3)
    now = time.time_ns()
    bad = {
        "short": [b"", b"SSIN", good[:HEADER.size + 8]],
        "malformed": [b"x" * 40, b"XXXX" + good[4:], good[:4] + struct.pack("<H", 99) + good[6:],
                      good + b"\0" * 8, other.encode([1.0, 2.0, 3.0], 201, now),
                      HEADER.pack(INPUT_MAGIC, 1, 2, 202, layout_id(NAMES), now) + struct.pack("<2d", 1, 2)],
        "out_of_range": [snd.packet([150.0, 0.0, 0.0], seq=203), snd.packet([10.0, -1.0, 0.0], seq=204),
                         snd.packet([10.0, 0.0, math.nan], seq=205), snd.packet([10.0, 0.0, math.inf], seq=206)],
        "stale": [snd.packet([30.0, 0.0, 0.0], seq=99), snd.packet([30.0, 0.0, 0.0], seq=100),
                  snd.packet([30.0, 0.0, 0.0], seq=300, stamp_ns=now - 5_000_000_000),
                  snd.packet([30.0, 0.0, 0.0], seq=301, stamp_ns=now + 5_000_000_000)],
    }
    for pkts in bad.values():
        for p in pkts:
            snd.send_raw(p)
    total = 1 + sum(len(v) for v in bad.values())
    u = drain(src, total)
    assert u.tolist() == [20.0, 5.0, 0.1]  # the last good input holds
    c = src.counts
    assert (c.received, c.accepted) == (total, 1)
    assert {k: getattr(c, k) for k in bad} == {k: len(v) for k, v in bad.items()}
    assert c.to_dict()["dropped"] == total - 1


def test_sequence_numbers_wrap_around(link):
    src, snd = link
    snd.send([1.0, 0.0, 0.0], seq=0xFFFFFFFF)
    snd.send([2.0, 0.0, 0.0], seq=3)
    assert drain(src, 2).tolist() == [2.0, 0.0, 0.0]
    assert src.counts.accepted == 2


def test_age_check_can_be_turned_off():
    with UdpInputSource("127.0.0.1:0", NAMES, max_age=None) as src, InputSender(src.address, NAMES) as snd:
        snd.send([3.0, 0.0, 0.0], stamp_ns=0)
        assert drain(src, 1).tolist() == [3.0, 0.0, 0.0]


def test_initial_inputs_are_checked():
    with pytest.raises(ValidationError, match="throttle"):
        UdpInputSource("127.0.0.1:0", NAMES, ranges=RANGES, initial=[120.0, 0.0, 0.0])
    with pytest.raises(ValidationError, match="3 values|inputs"):
        UdpInputSource("127.0.0.1:0", NAMES, initial=[1.0])


def test_ranges_come_from_the_model_or_the_caller():
    assert input_ranges(KinematicCar()) == RANGES
    assert input_ranges(block_model()) == ((-10.0, 10.0),)
    assert input_ranges(block_model(), {"force": (0.0, 1.0)}) == ((0.0, 1.0),)
    with pytest.raises(ValidationError, match="forc"):
        input_ranges(block_model(), {"forc": (0.0, 1.0)})


def test_addresses_are_parsed():
    assert parse_address("127.0.0.1:5600") == ("127.0.0.1", 5600)
    assert parse_address("[::1]:7") == ("::1", 7)
    for bad in ("localhost", ":5600", "host:port", "h:70000"):
        with pytest.raises(ValidationError, match="HOST:PORT"):
            parse_address(bad)


def test_published_names_default_to_the_motion_set_present():
    outs = KinematicCar.output_names
    assert state_names(outs) == ("x", "y", "heading", "longitudinal_velocity",
                                 "longitudinal_acceleration", "yaw_rate")
    assert state_names(("speed", "position")) == ("speed", "position")
    assert state_names(outs, ["engine_speed", "x"]) == ("engine_speed", "x")
    with pytest.raises(ValidationError, match="did you mean 'heading'"):
        state_names(outs, ["headng"])


def test_publisher_sends_description_then_decimated_states():
    outs = KinematicCar.output_names
    with StateReceiver() as rx, UdpStatePublisher(rx.address, outs, decimation=4, describe_every=0.01) as pub:
        for k in range(40):
            pub.publish(k, k * 1e-3, np.arange(len(outs), dtype=float) + k)
        got, end = [], time.monotonic() + 2.0
        while len(got) < 10 and time.monotonic() < end:
            got += rx.receive(timeout=0.05)
    assert pub.sent == 10 and pub.descriptions == 4 and pub.send_errors == 0
    assert rx.names == pub.names and rx.description["decimation"] == 4
    assert [s.step for s in got] == list(range(0, 40, 4))
    s = got[3]
    assert s.sim_time == pytest.approx(0.012)
    assert s.values["x"] == 12.0 and s.values["yaw_rate"] == 4.0 + 12.0


# --- who may drive: peer lock, sequence window and resync, shared-key signatures -------------

FORGED = [100.0, 0.0, 1.5]  # full throttle, steering 1.5 rad: what a forger would send
KEY = b"0123456789abcdef-test-key"


def feed(src: UdpInputSource, send, packets) -> list[list[float]]:
    """Send each packet with ``send`` and return the inputs held after each one arrived."""
    held = []
    for p in packets:
        send(p)
        held.append(drain(src, src.counts.received + 1).tolist())
    return held


def test_a_forged_far_ahead_packet_from_the_peer_does_not_capture_the_stream(link):
    src, snd = link
    for i in range(5):
        snd.send([10.0 + i, 0.0, 0.0])
    drain(src, 5)
    snd.send(FORGED, seq=snd.seq + 2**31 - 1)  # the packet, from the driver's own port
    legit = [[20.0 + i, 0.0, 0.1] for i in range(50)]
    held = feed(src, snd.send, legit)
    assert FORGED not in held
    assert held == legit  # every legitimate packet after it still reaches the model
    c = src.counts
    assert (c.accepted, c.too_far_ahead, c.stale, c.resyncs) == (55, 1, 0, 0)


def test_a_forged_packet_inside_the_window_holds_for_at_most_resync_after_packets(link):
    src, snd = link
    snd.send([10.0, 0.0, 0.0])
    drain(src, 1)
    snd.send(FORGED, seq=snd.seq + src.window)  # as far ahead as the window allows: taken
    assert drain(src, 2).tolist() == FORGED
    legit = [[20.0 + i, 0.0, 0.0] for i in range(25)]
    held = feed(src, snd.send, legit)
    n = src.resync_after
    assert held[:n - 1] == [FORGED] * (n - 1)  # refused as stale ...
    assert held[n - 1:] == legit[n - 1:]       # ... until the sender's run resynchronises
    assert (src.counts.stale, src.counts.resyncs) == (n - 1, 1)


@pytest.mark.parametrize("first", [100, 0xFFFFFFFB])  # the second wraps: 0xFFFFFFFB + 10 is 5
def test_window_boundaries_and_wrap_around(first):
    with UdpInputSource("127.0.0.1:0", NAMES, window=10) as src, InputSender(src.address, NAMES) as snd:
        def at(ahead: int, v: float) -> bytes:
            return snd.packet([v, 0.0, 0.0], seq=first + ahead)
        held = feed(src, snd.send_raw, [at(0, 1.0), at(11, 2.0), at(10, 3.0), at(10, 4.0), at(9, 5.0),
                                        at(9 + 2**31, 6.0), at(10 + 2**31, 7.0), at(20, 8.0)])
        assert [u[0] for u in held] == [1.0, 1.0, 3.0, 3.0, 3.0, 3.0, 3.0, 8.0]
        c = src.counts
        assert (c.accepted, c.too_far_ahead, c.stale) == (3, 2, 3)


def test_window_and_resync_settings_are_checked():
    for bad in (0, 2**31, True, 1.5):
        with pytest.raises(ValidationError, match="window"):
            UdpInputSource("127.0.0.1:0", NAMES, window=bad)
    with pytest.raises(ValidationError, match="resync_after"):
        UdpInputSource("127.0.0.1:0", NAMES, resync_after=1)


def test_a_sender_that_restarts_its_count_is_followed_after_resync_after_packets():
    with UdpInputSource("127.0.0.1:0", NAMES, resync_after=5) as src, InputSender(src.address, NAMES) as snd:
        feed(src, snd.send, [[1.0 + i, 0.0, 0.0] for i in range(10)])
        restarted = [snd.packet([50.0 + i, 0.0, 0.0], seq=1 + i) for i in range(7)]
        held = feed(src, snd.send_raw, restarted)
        assert [u[0] for u in held] == [10.0] * 4 + [54.0, 55.0, 56.0]
        assert (src.counts.stale, src.counts.resyncs, src.counts.accepted) == (4, 1, 13)
        # replays of one old packet are not a run: never a resync
        feed(src, snd.send_raw, [snd.packet([3.0, 0.0, 0.0], seq=3)] * 8)
        assert src.value.tolist() == [56.0, 0.0, 0.0] and src.counts.resyncs == 1


def test_nobody_but_the_peer_and_no_bad_signature_can_trigger_a_resync():
    with UdpInputSource("127.0.0.1:0", NAMES, resync_after=3, key=KEY) as src, \
            InputSender(src.address, NAMES, key=KEY) as snd, InputSender(src.address, NAMES, key=KEY) as stranger, \
            InputSender(src.address, NAMES, key=b"another-key-of-16+bytes") as wrong_key:
        feed(src, snd.send, [[1.0 + i, 0.0, 0.0] for i in range(10)])
        assert src.peer == ("127.0.0.1", snd.address[1])
        # a correctly signed run from another port, and a run signed with another key from the
        # peer's own port: both refused before the sequence check, so no resync
        feed(src, stranger.send_raw, [stranger.packet(FORGED, seq=1 + i) for i in range(6)])
        feed(src, snd.send_raw, [wrong_key.packet(FORGED, seq=1 + i) for i in range(6)])
        assert src.value.tolist() == [10.0, 0.0, 0.0]
        c = src.counts
        assert (c.wrong_peer, c.bad_mac, c.resyncs, c.accepted) == (6, 6, 0, 10)


@pytest.fixture
def other_host() -> str:
    """A second loopback address (Linux routes all of 127/8 to lo)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.2", 0))
        except OSError:
            pytest.skip("127.0.0.2 is not a loopback address here (only Linux routes all of 127/8)")
    return "127.0.0.2:0"


def test_the_first_valid_sender_is_locked_and_others_are_refused(link, other_host):
    src, snd = link
    assert src.peer is None and not src.peer_fixed
    with InputSender(src.address, NAMES) as early:
        early.send_raw(b"garbage from an early stranger")  # an invalid packet does not take the lock
        drain(src, 1)
        assert src.peer is None
        snd.send([10.0, 0.0, 0.0])
        assert drain(src, 2).tolist() == [10.0, 0.0, 0.0]
        assert src.peer == ("127.0.0.1", snd.address[1])
        early.send(FORGED, seq=snd.seq + 1)  # another port of the same host
        with InputSender(src.address, NAMES, source=other_host) as far:  # another address
            far.send(FORGED, seq=snd.seq + 2)
            assert drain(src, 4).tolist() == [10.0, 0.0, 0.0]
        snd.send([11.0, 0.0, 0.0])
        assert drain(src, 5).tolist() == [11.0, 0.0, 0.0]
    assert (src.counts.wrong_peer, src.counts.accepted) == (2, 2)


def test_a_configured_peer_is_the_only_sender_accepted(other_host):
    codec = InputCodec(NAMES, RANGES)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as me:
        me.bind(("127.0.0.1", 0))
        port = me.getsockname()[1]
        with UdpInputSource("127.0.0.1:0", NAMES, peer=f"localhost:{port}") as src, \
                InputSender(src.address, NAMES) as stranger:
            assert src.peer == ("127.0.0.1", port) and src.peer_fixed  # the name is resolved once
            stranger.send(FORGED)  # first, valid, but not the peer
            me.sendto(codec.encode([10.0, 0.0, 0.0], 1, time.time_ns()), src.address)
            assert drain(src, 2).tolist() == [10.0, 0.0, 0.0]
            assert (src.counts.wrong_peer, src.counts.accepted) == (1, 1)
    # port 0: any port of that host (a sender that restarts on a new port); other hosts refused
    with UdpInputSource("127.0.0.1:0", NAMES, peer="127.0.0.1:0") as src, \
            InputSender(src.address, NAMES) as a, InputSender(src.address, NAMES) as b, \
            InputSender(src.address, NAMES, source=other_host) as c:
        a.send([1.0, 0.0, 0.0])
        b.send([2.0, 0.0, 0.0], seq=2)
        c.send(FORGED, seq=3)
        assert drain(src, 3).tolist() == [2.0, 0.0, 0.0] and src.counts.wrong_peer == 1
        assert src.peer == ("127.0.0.1", 0)


def test_bad_peers_are_refused_with_the_expected_form():
    with pytest.raises(ValidationError, match="HOST:PORT"):
        UdpInputSource("127.0.0.1:0", NAMES, peer="localhost")
    with pytest.raises(ValidationError, match=r"peer '\[::1\]:5600' is not an IPv4 address"):
        UdpInputSource("127.0.0.1:0", NAMES, peer="[::1]:5600")


def test_with_a_key_only_correctly_signed_packets_are_accepted():
    plain = InputCodec(NAMES, RANGES)
    with UdpInputSource("127.0.0.1:0", NAMES, ranges=RANGES, key=KEY) as src, \
            InputSender(src.address, NAMES, key=KEY) as snd, \
            InputSender(src.address, NAMES, key=b"another-key-of-16+bytes") as forger:
        assert src.signed and snd.codec.size == 24 + 3 * 8 + 32
        forger.send(FORGED)  # signed with another key, first: does not take the lock
        good = snd.packet(FORGED, seq=50)
        flipped = bytearray(good)
        flipped[30] ^= 0x01  # a value's bit
        bad = [plain.encode(FORGED, 51, time.time_ns()),  # unsigned
               forger.packet(FORGED, seq=52), bytes(flipped),
               good[:-32] + bytes(32),  # zeroed tag
               good[:-32] + good[-32:][::-1]]
        feed(src, snd.send_raw, bad)
        assert src.value.tolist() == [0.0, 0.0, 0.0] and src.peer is None
        snd.send([30.0, 5.0, 0.2])
        assert drain(src, 1 + len(bad) + 1).tolist() == [30.0, 5.0, 0.2]
        assert src.peer == ("127.0.0.1", snd.address[1])
        assert (src.counts.bad_mac, src.counts.accepted) == (1 + len(bad), 1)
    with UdpInputSource("127.0.0.1:0", NAMES) as src, InputSender(src.address, NAMES, key=KEY) as snd:
        snd.send([30.0, 5.0, 0.2])  # signed, but the runner has no key to check it
        assert drain(src, 1).tolist() == [0.0, 0.0, 0.0] and src.counts.bad_mac == 1


def test_malformed_and_tampered_datagrams_never_reach_the_model():
    rng = np.random.default_rng(16)
    with UdpInputSource("127.0.0.1:0", NAMES, ranges=RANGES, key=KEY) as src, \
            InputSender(src.address, NAMES, key=KEY) as snd:
        snd.send([10.0, 0.0, 0.0])
        drain(src, 1)
        good = snd.packet(FORGED)
        cases = [good[:n] for n in range(len(good))] + [good + b"\0"]
        for i in range(len(good)):  # every single-byte change
            b = bytearray(good)
            b[i] ^= 1 << int(rng.integers(8))
            cases.append(bytes(b))
        cases += [rng.bytes(int(n)) for n in rng.integers(0, 120, 50)]
        cases += [good[:4] + rng.bytes(len(good) - 4) for _ in range(20)]
        for p in cases:
            snd.send_raw(p)
        u = drain(src, 1 + len(cases))
        assert u.tolist() == [10.0, 0.0, 0.0]
        c = src.counts
        assert c.received == 1 + len(cases) and c.accepted == 1
        assert c.short + c.malformed + c.bad_mac == len(cases)
        snd.send_raw(good)  # the untouched packet still goes through
        assert drain(src, 2 + len(cases)).tolist() == FORGED


def test_packet_mac_is_hmac_sha256_and_keys_are_loaded_from_a_file_or_the_environment(tmp_path):
    data = bytes(range(48))
    for key in (KEY, b"k" * 64, b"long" * 40):
        assert PacketMac(key).sign(data) == hmac.digest(key, data, "sha256")
    assert PacketMac(KEY).verify(memoryview(data), hmac.digest(KEY, data, "sha256"))
    assert "test-key" not in repr(PacketMac(KEY))
    f = tmp_path / "udp.key"
    f.write_text("00112233445566778899aabbccddeeff\n")
    assert load_key(f) == b"00112233445566778899aabbccddeeff"
    assert load_key(None, env={KEY_ENV: "from-the-environment"}) == b"from-the-environment"
    assert load_key(None, env={}) is None
    with pytest.raises(ValidationError, match=r"key file '.*missing\.key': cannot be read"):
        load_key(tmp_path / "missing.key")
    f.write_text("short\n")
    with pytest.raises(ValidationError, match=r"udp\.key' has 5 bytes; expected at least 16"):
        load_key(f)
    with pytest.raises(ValidationError, match=r"SURROSIM_UDP_KEY has 3 bytes"):
        load_key(None, env={KEY_ENV: "abc"})
