"""The bridge protocol's host codec against the shared vectors in arduino/protocol/bridge.toml."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.errors import ProtocolError
from rig.protocols import bridge as br
from rig.protocols.bridge_spec import MAX_PAYLOAD, VECTORS, Type

ARDUINO = Path(__file__).resolve().parents[1] / "arduino"


def _generator():
    spec = importlib.util.spec_from_file_location("bridge_generate", ARDUINO / "protocol" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_generated_tables_match_the_spec_file():
    generate = _generator()
    outputs = generate.outputs(generate.load())
    assert sorted(p.name for p in outputs) == ["bridge_protocol.h", "bridge_spec.py"]
    for path, text in outputs.items():
        assert path.read_text() == text, f"{path} is stale: run arduino/protocol/generate.py"


@pytest.mark.parametrize("name, seq, type_, payload, frame", VECTORS, ids=[v[0] for v in VECTORS])
def test_shared_vectors_encode_and_decode(name, seq, type_, payload, frame):
    assert br.encode(seq, type_, payload) == frame
    assert br.decode(frame) == br.Frame(seq, type_, payload)
    assert br.FrameDecoder().feed(b"\x00\xa5" + frame[:5]) == []


def test_crc_is_ccitt_false():
    assert br.crc16(b"123456789") == 0x29B1


def test_servo_request_layout():
    packet = bytes.fromhex("FF FF 09 FD 04 C8 36 3A 02")
    assert br.parse_servo_request(br.decode(br.servo(8, packet, True, 50)).payload) == (50, True, packet)


def test_hello_reply_and_error_decode():
    hello = dict((v[0], v) for v in VECTORS)["hello_reply"]
    info = br.HelloReply.parse(hello[3])
    assert info.version == 2 and info.max_payload == MAX_PAYLOAD and info.servo_baud == 57600
    timeout = dict((v[0], v) for v in VECTORS)["servo_timeout"]
    assert br.error_of(br.decode(timeout[4])) == (br.Error.SERVO_TIMEOUT, 0)


frames = st.builds(br.encode, st.integers(0, 255), st.sampled_from(list(Type)), st.binary(max_size=MAX_PAYLOAD))


@given(frames, st.integers(min_value=0), st.integers(1, 255))
def test_any_single_byte_corruption_is_caught(frame, index, flip):
    corrupted = bytearray(frame)
    corrupted[index % len(frame)] ^= flip
    with pytest.raises(ProtocolError):
        br.decode(bytes(corrupted))


@given(st.binary(max_size=200), frames, st.integers(1, 9))
def test_decoder_finds_a_frame_after_noise_in_any_chunking(noise, frame, chunk):
    decoder = br.FrameDecoder()
    stream = noise + frame
    found = []
    for i in range(0, len(stream), chunk):
        found += decoder.feed(stream[i:i + chunk])
    if br.decode(frame) not in found:
        # only a valid frame formed by the noise and overlapping the real one may hide it
        assert any(_straddles(stream, f.encode(), len(noise)) for f in found)


def _straddles(stream: bytes, frame: bytes, boundary: int) -> bool:
    return any(start < boundary < start + len(frame)
               for start in range(len(stream)) if stream.startswith(frame, start))


def test_payload_too_long_is_refused():
    with pytest.raises(ValueError):
        br.encode(0, Type.PING, bytes(MAX_PAYLOAD + 1))


@pytest.mark.parametrize("claimed", [5, 40, MAX_PAYLOAD])
def test_a_stray_partial_sync_never_holds_back_the_frame_after_it(claimed):
    frame = br.ping(7, b"hi")
    decoder = br.FrameDecoder()
    assert decoder.feed(b"\xa5\x5a" + bytes([claimed]) + frame) == [br.Frame(7, Type.PING, b"hi")]
    assert decoder.feed(br.ping(8)) == [br.Frame(8, Type.PING, b"")]
