"""The segflow wire format, version 1, in Python (see framework/src/wire.rs for the spec).

Every number is little-endian; a str is a u16 byte length followed by UTF-8. A message is
``b"SF"``, the version byte, the kind byte, the stream name, the u64 sequence number, then the
body of its kind. Bytes after the body are an error.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import List, Tuple, Union

WIRE_VERSION = 1
MAGIC = b"SF"

SAMPLES, CHANGE_POINT, SEGMENT, CLUSTER_LABEL, GAP, END_OF_STREAM = 1, 2, 3, 4, 5, 6


class WireError(ValueError):
    """A payload that is not a valid version-1 segflow message."""


@dataclass
class Samples:
    recv_time_ns: int
    channels: List[Tuple[str, str]]  # (name, unit)
    timestamps_ns: List[int]
    values: List[float]  # sample-major: sample i, channel j at i * len(channels) + j


@dataclass
class ChangePoint:
    t_ns: int
    index: int
    score: float
    probability: float


@dataclass
class Segment:
    start_ns: int
    end_ns: int
    start_index: int
    end_index: int
    label: str


@dataclass
class ClusterLabel:
    start_ns: int
    end_ns: int
    cluster: int
    label: str


@dataclass
class Gap:
    from_ns: int
    to_ns: int
    reason: str


@dataclass
class EndOfStream:
    pass


Body = Union[Samples, ChangePoint, Segment, ClusterLabel, Gap, EndOfStream]


@dataclass
class Message:
    stream: str
    seq: int
    body: Body = field(default_factory=EndOfStream)


def _str(s: str) -> bytes:
    b = s.encode("utf-8")
    if len(b) > 0xFFFF:
        raise WireError(f"string of {len(b)} bytes is too long (at most 65535)")
    return struct.pack("<H", len(b)) + b


def encode(msg: Message) -> bytes:
    body = msg.body
    kinds = {Samples: SAMPLES, ChangePoint: CHANGE_POINT, Segment: SEGMENT,
             ClusterLabel: CLUSTER_LABEL, Gap: GAP, EndOfStream: END_OF_STREAM}
    out = [MAGIC, bytes([WIRE_VERSION, kinds[type(body)]]), _str(msg.stream), struct.pack("<Q", msg.seq)]
    if isinstance(body, Samples):
        n, c = len(body.timestamps_ns), len(body.channels)
        if len(body.values) != n * c:
            raise WireError(f"{len(body.values)} values for {n} samples of {c} channels")
        out.append(struct.pack("<qH", body.recv_time_ns, c))
        for name, unit in body.channels:
            out += [_str(name), _str(unit)]
        out.append(struct.pack(f"<I{n}q{n * c}d", n, *body.timestamps_ns, *body.values))
    elif isinstance(body, ChangePoint):
        out.append(struct.pack("<qQdd", body.t_ns, body.index, body.score, body.probability))
    elif isinstance(body, Segment):
        out += [struct.pack("<qqQQ", body.start_ns, body.end_ns, body.start_index, body.end_index), _str(body.label)]
    elif isinstance(body, ClusterLabel):
        out += [struct.pack("<qqq", body.start_ns, body.end_ns, body.cluster), _str(body.label)]
    elif isinstance(body, Gap):
        out += [struct.pack("<qq", body.from_ns, body.to_ns), _str(body.reason)]
    return b"".join(out)


class _Reader:
    def __init__(self, buf: bytes):
        self.buf, self.pos = memoryview(buf), 0

    def take(self, field_name: str, n: int) -> bytes:
        if self.pos + n > len(self.buf):
            raise WireError(f"truncated message: needed {self.pos + n - len(self.buf)} more bytes "
                            f"for {field_name} at offset {self.pos}")
        b = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return b

    def unpack(self, field_name: str, fmt: str):
        return struct.unpack(fmt, self.take(field_name, struct.calcsize(fmt)))

    def string(self, field_name: str) -> str:
        (n,) = self.unpack(field_name, "<H")
        raw = self.take(field_name, n)
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise WireError(f"field {field_name} is not valid UTF-8") from e


def decode(payload: bytes) -> Message:
    r = _Reader(payload)
    if r.take("magic", 2) != MAGIC:
        raise WireError("not a segflow message (expected magic bytes \"SF\")")
    version, kind = r.unpack("header", "<BB")
    if version != WIRE_VERSION:
        raise WireError(f"unsupported wire version {version} (this module reads version {WIRE_VERSION})")
    stream = r.string("stream")
    (seq,) = r.unpack("seq", "<Q")
    if kind == SAMPLES:
        recv, c = r.unpack("samples header", "<qH")
        channels = [(r.string("channel name"), r.string("channel unit")) for _ in range(c)]
        (n,) = r.unpack("n_samples", "<I")
        ts = list(r.unpack("timestamps", f"<{n}q"))
        values = list(r.unpack("values", f"<{n * c}d"))
        body: Body = Samples(recv, channels, ts, values)
    elif kind == CHANGE_POINT:
        body = ChangePoint(*r.unpack("change point", "<qQdd"))
    elif kind == SEGMENT:
        body = Segment(*r.unpack("segment", "<qqQQ"), r.string("label"))
    elif kind == CLUSTER_LABEL:
        body = ClusterLabel(*r.unpack("cluster label", "<qqq"), r.string("label"))
    elif kind == GAP:
        body = Gap(*r.unpack("gap", "<qq"), r.string("reason"))
    elif kind == END_OF_STREAM:
        body = EndOfStream()
    else:
        raise WireError(f"unknown message kind {kind} (version 1 defines kinds 1 to 6)")
    if r.pos != len(payload):
        raise WireError(f"{len(payload) - r.pos} unexpected bytes after the end of the message")
    return Message(stream, seq, body)
