"""Tests of the wmr protocol codec and the ROSArduinoBridge codec (no I/O)."""

import dataclasses
import json
import math
import pathlib
import random

import pytest

from wmr_backstepping.hardware import protocol
from wmr_backstepping.hardware import rosarduino

VECTORS = pathlib.Path(__file__).parent / 'vectors' / 'serial_protocol.json'


@pytest.fixture(scope='module')
def vectors():
    """Load the shared test vectors."""
    with open(VECTORS, encoding='utf-8') as stream:
        return json.load(stream)


def _message(vector):
    cls = getattr(protocol, vector['type'])
    return cls(**vector['fields'])


def test_vectors_cover_every_message_type(vectors):
    types = {vector['type_id'] for vector in vectors['frames']}
    assert types == {int(t) for t in protocol.MsgType}
    assert vectors['protocol_version'] == protocol.PROTOCOL_VERSION


def test_crc_parameters_and_cases(vectors):
    crc = vectors['crc']
    assert protocol.crc32(b'123456789') == crc['check'] == 0xCBF43926
    for case in crc['cases']:
        assert protocol.crc32(bytes.fromhex(case['data_hex'])) == case['crc']


def test_cobs_vectors(vectors):
    for case in vectors['cobs']:
        data = bytes.fromhex(case['data_hex'])
        encoded = bytes.fromhex(case['encoded_hex'])
        assert protocol.cobs_encode(data) == encoded
        assert 0 not in encoded
        assert protocol.cobs_decode(encoded) == data


def test_frame_vectors_encode_and_decode(vectors):
    for vector in vectors['frames']:
        message = _message(vector)
        assert int(message.TYPE) == vector['type_id']
        assert protocol.pack_payload(message).hex() == vector['payload_hex']
        wire = bytes.fromhex(vector['frame_hex'])
        assert protocol.encode(message, vector['seq']) == wire, vector['name']
        parser = protocol.FrameParser()
        packets = parser.feed(wire)
        assert packets == [protocol.Packet(seq=vector['seq'], message=message)], vector['name']
        assert parser.stats.bad_frames == 0


def test_frame_vectors_byte_by_byte_and_concatenated(vectors):
    wire = b''.join(bytes.fromhex(v['frame_hex']) for v in vectors['frames'])
    expected = [protocol.Packet(v['seq'], _message(v)) for v in vectors['frames']]
    parser = protocol.FrameParser()
    packets = []
    for byte in wire:
        packets += parser.feed(bytes([byte]))
    assert packets == expected
    assert protocol.FrameParser().feed(wire) == expected


def test_invalid_vectors_are_counted_not_decoded(vectors):
    for vector in vectors['invalid']:
        parser = protocol.FrameParser()
        assert parser.feed(bytes.fromhex(vector['wire_hex'])) == [], vector['name']
        counts = {'crc': parser.stats.crc_errors, 'format': parser.stats.format_errors,
                  'overflow': parser.stats.overflows}
        assert counts[vector['error']] == 1 and sum(counts.values()) == 1, vector['name']


def test_stream_vectors(vectors):
    by_name = {v['name']: v for v in vectors['frames']}
    for vector in vectors['streams']:
        parser = protocol.FrameParser()
        packets = parser.feed(bytes.fromhex(vector['wire_hex']))
        expected = [protocol.Packet(by_name[n]['seq'], _message(by_name[n]))
                    for n in vector['frames']]
        assert packets == expected
        assert parser.stats.crc_errors == vector['crc_errors']
        assert parser.stats.format_errors == vector['format_errors']
        assert parser.stats.overflows == vector['overflows']


def test_garbage_before_a_frame_costs_only_itself():
    frame = protocol.encode(protocol.SetSpeed(10, -10), 3)
    parser = protocol.FrameParser()
    packets = parser.feed(b'\x13\x37\xff' + frame)
    assert packets == [protocol.Packet(3, protocol.SetSpeed(10, -10))]
    assert parser.stats.format_errors == 1


@pytest.mark.parametrize('message, field', [
    (protocol.SetSpeed(2 ** 31, 0), 'left'),
    (protocol.SetSpeed(0, -2 ** 31 - 1), 'right'),
    (protocol.SetConfig(-1, 500), 'sample_period_ms'),
    (protocol.Hello(256), 'host_version'),
    (protocol.SetPid(math.nan, 0.0, 0.0, 0.0), 'kp'),
    (protocol.SetPid(0.0, math.inf, 0.0, 0.0), 'ki'),
    (protocol.EncoderReport(time_us=2 ** 32), 'time_us'),
    (protocol.SetSpeed(1.5, 0), 'left'),
])
def test_encode_refuses_out_of_range_fields(message, field):
    with pytest.raises(ValueError, match=field):
        protocol.encode(message, 0)


def test_encode_refuses_bad_sequence_and_non_messages():
    with pytest.raises(ValueError, match='seq'):
        protocol.encode(protocol.Stop(), 256)
    with pytest.raises(ValueError, match='not a protocol message'):
        protocol.pack_payload(object())


def _random_message(rng):
    choice = rng.randrange(9)
    i32 = (lambda: rng.randrange(-2 ** 31, 2 ** 31))
    if choice == 0:
        return protocol.Hello(rng.randrange(256))
    if choice == 1:
        return protocol.SetSpeed(i32(), i32())
    if choice == 2:
        return protocol.Stop()
    if choice == 3:
        return protocol.ResetCounters()
    if choice == 4:
        # Values exactly representable in float32, so they compare equal after decoding.
        return protocol.SetPid(*(rng.randrange(-4096, 4096) / 64.0 for _ in range(4)))
    if choice == 5:
        return protocol.SetConfig(rng.randrange(65536), rng.randrange(65536))
    if choice == 6:
        return protocol.HelloReply(*(rng.randrange(256) for _ in range(4)),
                                   *(rng.randrange(65536) for _ in range(3)),
                                   rng.randrange(2 ** 32))
    if choice == 7:
        return protocol.EncoderReport(rng.randrange(2 ** 32), i32(), i32(), rng.randrange(256),
                                      rng.randrange(256))
    return protocol.Ack(rng.randrange(256), rng.randrange(256), rng.randrange(256))


def _feed_in_chunks(parser, data, rng):
    packets = []
    index = 0
    while index < len(data):
        step = rng.randrange(1, 40)
        packets += parser.feed(data[index:index + step])
        index += step
    return packets


def test_random_messages_round_trip_through_chunked_stream():
    rng = random.Random(1)
    sent = [protocol.Packet(rng.randrange(256), _random_message(rng)) for _ in range(3000)]
    wire = b''.join(protocol.encode(p.message, p.seq) for p in sent)
    assert _feed_in_chunks(protocol.FrameParser(), wire, rng) == sent


def test_parser_on_random_bytes_never_raises_nor_invents_frames():
    rng = random.Random(2)
    parser = protocol.FrameParser()
    total = 0
    for _ in range(3000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120)))
        if rng.random() < 0.3:
            data = data.replace(b'\x00', b'')  # long zero-free runs exercise the overflow path
        total += len(data)
        assert parser.feed(data) == []
    assert parser.stats.bytes_in == total
    assert parser.stats.bad_frames > 0
    assert parser.stats.overflows > 0


def _mutate(data, rng):
    data = bytearray(data)
    for _ in range(rng.randrange(1, 6)):
        if not data:
            break
        kind = rng.randrange(6)
        index = rng.randrange(len(data))
        if kind == 0:
            data[index] ^= 1 << rng.randrange(8)
        elif kind == 1:
            data[index] = rng.randrange(256)
        elif kind == 2:
            del data[index:index + rng.randrange(1, 8)]
        elif kind == 3:
            data[index:index] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 8)))
        elif kind == 4:
            start = rng.randrange(len(data))
            data[index:index] = data[start:start + rng.randrange(1, 30)]  # duplicated chunk
        else:
            data[index] = 0  # a spurious delimiter
    return bytes(data)


def test_parser_on_mutated_streams_yields_only_frames_that_were_sent():
    rng = random.Random(3)
    for case in range(2000):
        sent = [protocol.Packet(rng.randrange(256), _random_message(rng))
                for _ in range(rng.randrange(1, 6))]
        wire = b''.join(protocol.encode(p.message, p.seq) for p in sent)
        parser = protocol.FrameParser()
        packets = _feed_in_chunks(parser, _mutate(wire, rng), rng)
        for packet in packets:
            assert packet in sent, f'case {case}: invented {packet}'


def test_untouched_frames_survive_surrounding_mutations():
    rng = random.Random(4)
    kept = []
    wire = bytearray()
    for _ in range(500):
        packet = protocol.Packet(rng.randrange(256), _random_message(rng))
        frame = protocol.encode(packet.message, packet.seq)
        if rng.random() < 0.5:
            wire += _mutate(frame, rng)[1:-1]  # a damaged frame, delimiters removed...
            wire += bytes(rng.randrange(1, 256) for _ in range(rng.randrange(0, 50)))
        else:
            kept.append(packet)
            wire += frame  # ... cannot take an intact frame down with it
    packets = _feed_in_chunks(protocol.FrameParser(), bytes(wire), rng)
    assert [p for p in packets if p in kept] == kept


def test_decode_payload_errors_are_protocol_errors():
    with pytest.raises(protocol.ProtocolError, match='unknown message type'):
        protocol.decode_payload(0x55, b'')
    with pytest.raises(protocol.ProtocolError, match='payload must be 8 bytes'):
        protocol.decode_payload(int(protocol.MsgType.SET_SPEED), b'\x00')
    assert isinstance(protocol.ProtocolError('x'), ValueError)


def test_message_dataclasses_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        protocol.SetSpeed(1, 2).left = 3


# -- ROSArduinoBridge codec ----------------------------------------------------

def test_rosarduino_commands():
    assert rosarduino.encode_read_encoders() == b'e\r'
    assert rosarduino.encode_reset_encoders() == b'r\r'
    assert rosarduino.encode_motor_speeds(12, -7) == b'm 12 -7\r'
    assert rosarduino.encode_raw_pwm(255, -255) == b'o 255 -255\r'
    assert rosarduino.encode_pid(20, 12, 0, 50) == b'u 20:12:0:50\r'
    with pytest.raises(ValueError, match='left'):
        rosarduino.encode_raw_pwm(256, 0)
    with pytest.raises(ValueError, match='ko'):
        rosarduino.encode_pid(1, 1, 1, 0)
    with pytest.raises(ValueError, match='right'):
        rosarduino.encode_motor_speeds(0, 1.5)


def test_rosarduino_counts_per_frame():
    assert rosarduino.counts_per_frame(300.0) == 10
    assert rosarduino.counts_per_frame(-44.0) == -1
    assert rosarduino.counts_per_frame(1e9) == 32767
    with pytest.raises(ValueError, match='counts_per_s'):
        rosarduino.counts_per_frame(math.nan)


@pytest.mark.parametrize('line, expected', [
    ('12 -5', (12, -5)),
    ('2147483647 -2147483648', (2147483647, -2147483648)),
    ('0 0', (0, 0)),
    ('', None),
    ('OK', None),
    ('12', None),
    ('12 5 7', None),
    ('1 2x', None),
    ('2147483648 0', None),
    ('Invalid Command', None),
    ('-', None),
])
def test_rosarduino_encoder_reply_is_parsed_strictly(line, expected):
    assert rosarduino.parse_encoder_reply(line) == expected


def test_rosarduino_line_reader():
    reader = rosarduino.LineReader()
    assert reader.feed(b'12 3') == []
    assert reader.feed(b'4\r\nOK\r\n\r\n') == ['12 34', 'OK', '']
    assert reader.feed(b'\x00\xff1 2\r\n') == [None]
    assert reader.feed(b'7' * 200 + b'\r\n3 4\r\n') == [None, '3 4']
    assert reader.bad_lines == 2


def test_rosarduino_line_reader_on_random_bytes_never_raises():
    rng = random.Random(5)
    reader = rosarduino.LineReader()
    for _ in range(500):
        for line in reader.feed(bytes(rng.randrange(256) for _ in range(rng.randrange(80)))):
            assert line is None or rosarduino.parse_encoder_reply(line) is None \
                or len(line) <= rosarduino.MAX_LINE
