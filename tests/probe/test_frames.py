"""The line protocol parser: valid frames exactly once, everything else counted."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from palpate.errors import ProbeError
from palpate.probe.frames import (
    FrameParser,
    checksum,
    format_banner,
    format_sample,
    out_of_field,
)

#: The parser's rejection reasons as the malformed-input classes of the summary.
REASON_CLASS = {
    "empty": "empty line", "garbage": "random bytes", "no_checksum": "no checksum", "bad_checksum": "bad checksum",
    "not_ascii": "invalid UTF-8", "field_count": "field count", "bad_field": "bad field",
    "count_out_of_range": "count out of range", "overlong": "overlong",
}  # fmt: skip


def _parser() -> FrameParser:
    p = FrameParser()
    p.feed(format_banner())
    return p


def test_format_and_parse_round_trip() -> None:
    line = format_sample(17, 56667, 2048, 0x01)
    body = b"17,56667,2048,01"
    assert line == b"$" + body + b"*%02X\n" % checksum(body)
    p = _parser()
    (f,) = p.feed(line)
    assert (f.seq, f.t_us, f.raw_count, f.status, f.gap_before) == (17, 56667, 2048, 1, 0)
    assert p.banner is not None and p.banner.firmware == "1.2.0"


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"\n", "empty"),
        (b"hello\n", "garbage"),
        (b"$1,2,3,01\n", "no_checksum"),
        (b"$1,2,3,01*00\n", "bad_checksum"),
        (b"$\xff\xfe,2,3*00\n", "not_ascii"),
        (format_sample(1, 2, 3)[:-1].replace(b"$1,", b"$1,9,") + b"\n", "bad_checksum"),
        (b"$%s*%02X\n" % (b"1,2,3", checksum(b"1,2,3")), "field_count"),
        (b"$%s*%02X\n" % (b"1,2,3.5,01", checksum(b"1,2,3.5,01")), "bad_field"),
        (b"$%s*%02X\n" % (b"1,2,nan,01", checksum(b"1,2,nan,01")), "bad_field"),
        (b"$%s*%02X\n" % (b"1,2,,01", checksum(b"1,2,,01")), "bad_field"),
        (b"$%s*%02X\n" % (b"1,2,-1,01", checksum(b"1,2,-1,01")), "bad_field"),
        (b"$%s*%02X\n" % (b"1,2,4096,01", checksum(b"1,2,4096,01")), "count_out_of_range"),
        (b"$%s*%02X\n" % (b"1,2,65535,01", checksum(b"1,2,65535,01")), "count_out_of_range"),
        (b"$" + b"1" * 300 + b"\n", "overlong"),
    ],
)
@pytest.mark.hazard("P1", "P5")
def test_corpus_of_malformed_lines(line: bytes, reason: str, reliability) -> None:  # type: ignore[no-untyped-def]
    p = _parser()
    out = p.feed(line)
    reliability.count("probe_parser", "malformed_tried", cls=REASON_CLASS[reason])
    reliability.record("probe_parser", "malformed_accepted", len(out), of=1)
    assert out == []
    assert p.stats.rejected_frames.get(reason, 0) >= 1, p.stats.rejected_frames


@pytest.mark.hazard("P5")
def test_boundary_counts_accepted() -> None:
    p = _parser()
    frames = p.feed(format_sample(0, 0, 0) + format_sample(1, 1, 4095))
    assert [f.raw_count for f in frames] == [0, 4095]


@pytest.mark.hazard("P2")
def test_samples_before_the_banner_are_dropped() -> None:
    p = FrameParser()
    assert p.feed(b"\x00\xffboot" + format_sample(0, 0, 100) + b"$12,3") == []
    assert p.stats.rejected_frames["before_handshake"] == 1
    assert len(p.feed(b"\n" + format_banner() + format_sample(1, 10, 100))) == 1


@pytest.mark.hazard("P2")
def test_foreign_protocol_version_is_refused() -> None:
    with pytest.raises(ProbeError, match="protocol 2"):
        FrameParser().feed(format_banner("2.0.0", proto=2))


@pytest.mark.hazard("P3")
def test_gaps_duplicates_reorder_and_wraps() -> None:
    p = _parser()
    seqs = [65533, 65534, 65535, 0, 2, 2, 1, 3, 7]
    frames = p.feed(b"".join(format_sample(s, i * 3333, 100) for i, s in enumerate(seqs)))
    assert [f.seq for f in frames] == [65533, 65534, 65535, 0, 2, 3, 7]
    assert [f.gap_before for f in frames] == [0, 0, 0, 0, 1, 0, 3]
    s = p.stats
    assert (s.gaps, s.missing) == (2, 4)
    assert s.rejected_frames["duplicate"] == 1 and s.rejected_frames["out_of_order"] == 1


def test_timestamp_wrap_is_unwrapped() -> None:
    p = _parser()
    frames = p.feed(format_sample(0, 2**32 - 100, 1) + format_sample(1, 200, 1))
    assert frames[1].t_us - frames[0].t_us == 300


@pytest.mark.hazard("P1")
def test_crlf_cr_only_and_split_delimiters() -> None:
    a, b, c = (format_sample(i, i, 10 + i)[:-1] for i in range(3))
    p = _parser()
    data = a + b"\r\n" + b + b"\r" + c + b"\n"
    out = []
    for i in range(len(data)):  # one byte at a time: \r\n split across reads
        out += p.feed(data[i : i + 1])
    assert [f.seq for f in out] == [0, 1, 2]
    assert p.stats.rejected == 0


@pytest.mark.hazard("P7")
def test_out_of_field_status() -> None:
    assert out_of_field(0x04) and out_of_field(0x18) and not out_of_field(0x09)


frame_seqs = st.lists(st.binary(max_size=120), min_size=1, max_size=30)


@pytest.mark.hazard("P1")
@given(frame_seqs, st.data())
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_garbage_never_costs_a_valid_frame_and_never_raises(
    reliability, junk: list[bytes], data: st.DataObject  # type: ignore[no-untyped-def]
) -> None:
    # Valid frames interleaved with arbitrary bytes, each frame preceded by a newline or
    # glued to the garbage; the stream fed in arbitrary chunks.
    p = _parser()
    stream = bytearray()
    sent = []
    for i, j in enumerate(junk):
        stream += j
        if data.draw(st.booleans()):
            stream += b"\n"
        stream += format_sample(i, i * 3333, (i * 977) % 4096)
        sent.append(i)
    cuts = data.draw(st.lists(st.integers(1, 200), max_size=20))
    got = []
    pos = 0
    for c in cuts:
        got += p.feed(bytes(stream[pos : pos + c]))
        pos += c
    got += p.feed(bytes(stream[pos:]))
    want = {(i, (i * 977) % 4096) for i in sent}
    found = [(f.seq, f.raw_count) in want for f in got]
    reliability.count("probe_parser", "malformed_tried", sum(1 for j in junk if j), cls="random bytes")
    reliability.record("probe_parser", "malformed_accepted", found.count(False), of=sum(1 for j in junk if j))
    reliability.record("probe_parser", "valid_parsed", len({(f.seq, f.raw_count) for f in got} & want), of=len(sent))
    # Every valid frame is parsed exactly once; garbage is never accepted as a frame
    # (a garbage '$...*CK' line would have to carry a matching checksum and a seq that
    # fits; the frames carry consecutive seqs, so anything else shows up here).
    assert [f.seq for f in got] == sent
    assert [f.raw_count for f in got] == [(i * 977) % 4096 for i in sent]
    assert len(p._buf) <= p.max_line_length


@pytest.mark.hazard("P1")
def test_ten_thousand_garbage_bytes_lose_no_following_line(reliability) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    p = _parser()
    before = b"".join(format_sample(i, i, 100) for i in range(10))
    junk = rng.integers(0, 256, 10_000, dtype=np.uint8).tobytes()
    after = b"".join(format_sample(i, i, 200) for i in range(10, 40))
    got = p.feed(before + junk + after)
    reliability.record("probe_parser", "valid_parsed", len({f.seq for f in got} & set(range(40))), of=40, seed=0)
    assert [f.seq for f in got] == list(range(40))
    assert p.stats.rejected > 0
