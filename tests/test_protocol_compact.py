"""The compact result wire (`--wire compact`, protocol/compact.py): its round trip, its bin
midpoints, each of its strict refusals, and that the paper's wire stays the default."""

from __future__ import annotations

import numpy as np
import pytest
import zstandard

from skyseg_edge.config import MissionConfig
from skyseg_edge.protocol import (
    PAPER_RESULT_BYTES,
    CompactResult,
    DecodeError,
    RefinementResult,
    decode,
    encode,
    encoded_size,
    received_maps,
    wire_form,
)
from skyseg_edge.protocol import compact
from skyseg_edge.protocol.compact import block_bytes, compress_maps, decompress_maps, max_frame_bytes
from skyseg_edge.transport import Received, Transport, ZenohSettings, free_loopback_ports, keys, loopback_endpoint

SWARM = "skyseg"
NUM_CLASSES = 23


def result(hw=(3, 5), labels=None, probabilities=None) -> RefinementResult:
    rng = np.random.default_rng(7)
    labels = rng.integers(0, NUM_CLASSES, hw).astype(np.int16) if labels is None else labels
    probabilities = rng.random(hw).astype(np.float32) if probabilities is None else probabilities
    return RefinementResult(frame_id=4, follower_id=2, patch=(1, 0), labels=labels, probabilities=probabilities,
                            timings_ms={"follower_inference_wall_ms": 41.0})


def compact_payload(frame: bytes, hw=(3, 5)) -> bytes:
    """A result_compact payload carrying `frame` as it is, for the header's `hw`."""
    form = CompactResult(frame_id=4, follower_id=2, patch=(1, 0), hw=hw, frame=np.frombuffer(frame, np.uint8))
    return encode(form, swarm=SWARM, sender="follower-2")


def test_a_compact_result_decodes_to_the_same_labels_and_each_probabilitys_bin_midpoint():
    # Probabilities at and beside bin edges: bin q = min(floor(16 p), 15), midpoint (q + 0.5) / 16.
    probabilities = np.array([[0.0, 0.0624, 0.0625, 0.5, 0.51], [0.9375, 0.99, 1.0, 0.3, 0.1]], np.float32)
    labels = np.array([[0, 1, 22, 5, 5], [7, 7, 7, 3, 255]], np.int16)
    sent = result(hw=(2, 5), labels=labels, probabilities=probabilities)
    envelope = decode(encode(sent, swarm=SWARM, sender="follower-2", wire="compact"), expected_type=RefinementResult)
    got = envelope.message
    assert envelope.wire == "compact" and isinstance(got, RefinementResult)
    assert np.array_equal(got.labels, labels) and got.labels.dtype == np.int16
    midpoints = np.array([[1, 1, 3, 17, 17], [31, 31, 31, 9, 3]], np.float32) / 32
    assert got.probabilities.dtype == np.float32 and np.array_equal(got.probabilities, midpoints)
    assert (got.frame_id, got.follower_id, got.patch, got.timings_ms) == (4, 2, (1, 0), sent.timings_ms)
    assert envelope.data_bytes == wire_form(sent, "compact").data_bytes < sent.data_bytes


def test_an_odd_pixel_count_round_trips_and_the_in_process_maps_are_the_decoders():
    sent = result(hw=(3, 5))  # 15 pixels: the last confidence byte has a padding nibble
    decoded = decode(encode(sent, swarm=SWARM, sender="follower-2", wire="compact"), num_classes=NUM_CLASSES).message
    labels, probabilities = received_maps(sent.labels, sent.probabilities, "compact")
    assert np.array_equal(decoded.labels, sent.labels) and np.array_equal(labels, sent.labels)
    assert np.array_equal(decoded.probabilities, probabilities)
    assert np.abs(probabilities - sent.probabilities).max() <= 1 / 32
    assert received_maps(sent.labels, sent.probabilities, "paper") == (sent.labels, sent.probabilities)


def test_the_paper_wire_stays_the_default_with_the_papers_bytes():
    assert MissionConfig().wire == "paper"
    paper = RefinementResult(frame_id=12, follower_id=2, patch=(1, 0), labels=np.zeros((400, 600), np.int16),
                             probabilities=np.ones((400, 600), np.float32))
    assert wire_form(paper) is paper and paper.data_bytes == PAPER_RESULT_BYTES == 1_440_000
    payload = encode(paper, swarm=SWARM, sender="follower-2")
    envelope = decode(payload)
    assert envelope.wire == "paper" and envelope.data_bytes == 1_440_000
    assert len(payload) == encoded_size(paper, swarm=SWARM, sender="follower-2") == 1_440_288  # docs/wire-format.md
    assert np.shares_memory(envelope.message.labels, np.frombuffer(payload, np.uint8)), "still zero-copy"


def test_the_wire_is_a_mission_option_every_node_takes_from_the_command_line_or_a_mission_file(tmp_path):
    import argparse

    from skyseg_edge.cli import build_parser
    from skyseg_edge.config import add_mission_arguments, mission_config_from_args
    from skyseg_edge.mission_file import parse_with_mission_file

    parser = argparse.ArgumentParser()
    add_mission_arguments(parser)
    config = mission_config_from_args(parser.parse_args(["--wire", "compact"]))
    assert config.wire == "compact" and "--wire" in config.to_args()
    assert mission_config_from_args(parser.parse_args(config.to_args())) == config, "the launcher's children"
    with pytest.raises(SystemExit):
        parser.parse_args(["--wire", "lz4"])
    (tmp_path / "mission.toml").write_text('wire = "compact"\n')
    for node in (["leader"], ["follower", "--id", "1"], ["swarm"]):
        assert parse_with_mission_file(build_parser(), [*node, "--config", str(tmp_path / "mission.toml")]).wire \
            == "compact", node


def test_a_result_in_the_other_wire_is_refused_for_its_wire():
    sent = result()
    for wire, other in (("paper", "compact"), ("compact", "paper")):
        payload = encode(sent, swarm=SWARM, sender="follower-2", wire=wire)
        assert decode(payload, wire=wire).wire == wire
        with pytest.raises(DecodeError, match=f"in the {wire} wire") as refused:
            decode(payload, wire=other)
        assert refused.value.reason == "result_wire"


@pytest.mark.parametrize("frame, hw, problem", [
    (compress_maps(result(hw=(3, 4)).labels, result(hw=(3, 4)).probabilities), (3, 5), "declares 18 bytes"),
    (zstandard.ZstdCompressor(write_content_size=False).compress(bytes(23)), (3, 5), "declares no size"),
    (zstandard.ZstdCompressor().compress(bytes(5_000_000)), (3, 5), "declares 5000000 bytes"),
    (compress_maps(result().labels, result().probabilities)[:-3], (3, 5), "truncated|does not decompress"),
    (compress_maps(result().labels, result().probabilities) + b"\x00", (3, 5), "1 bytes follow"),
    (zstandard.ZstdCompressor().compress(bytes(15) + bytes([0] * 7 + [0x10])), (3, 5), "padding nibble"),
    (b"\x00" * 12, (3, 5), "not a zstd frame"),
], ids=["wrong-size", "no-size", "zip-bomb", "truncated", "trailing-bytes", "padding", "not-zstd"])
def test_a_compact_frame_of_the_wrong_size_shape_or_contents_is_refused(frame, hw, problem):
    with pytest.raises(DecodeError, match=problem) as refused:
        decode(compact_payload(frame, hw), num_classes=NUM_CLASSES)
    assert refused.value.reason == "wire"


def test_a_zip_bomb_is_refused_before_any_byte_is_decompressed(monkeypatch):
    bomb = zstandard.ZstdCompressor().compress(bytes(50_000_000))  # 50 MB of zeros in a few kB
    assert len(bomb) < 4_000
    monkeypatch.setattr(compact.zstandard, "ZstdDecompressor",
                        lambda **_: pytest.fail("decompressed a frame that declares the wrong size"))
    with pytest.raises(ValueError, match="declares 50000000 bytes"):
        decompress_maps(bomb, (400, 600))


def test_compact_labels_outside_the_class_count_and_sizes_beyond_the_limit_are_refused():
    labels = np.full((3, 5), 30, np.int16)
    payload = encode(result(labels=labels), swarm=SWARM, sender="follower-2", wire="compact")
    with pytest.raises(DecodeError, match=r"labels contain 30, outside \[0, 23\)"):
        decode(payload, num_classes=NUM_CLASSES)
    with pytest.raises(ValueError, match="class ids 0..255"):
        wire_form(result(labels=np.full((3, 5), 256, np.int16)), "compact")
    large = compact_payload(b"\x00" * 12, hw=(5000, 5))
    with pytest.raises(DecodeError, match="exceeds the limit"):
        decode(large)
    assert max_frame_bytes((400, 600)) >= block_bytes((400, 600)) == 360_000


def test_a_leader_counts_a_result_in_the_wire_it_did_not_ask_for_as_rejected():
    (port,) = free_loopback_ports(1)
    settings = ZenohSettings(listen=[loopback_endpoint(port)])
    with Transport(settings, swarm=SWARM, role="leader", node_id=0, followers=3) as leader:
        key = keys.result_key(SWARM, 2)
        compact = encode(result(), swarm=SWARM, sender="follower-2", wire="compact")
        assert leader.decode(Received(key, compact, 0), num_classes=NUM_CLASSES) is None
        assert leader.decode(Received(key, encode(result(), swarm=SWARM, sender="follower-2"), 0)) is not None
        assert leader.counters.snapshot()["rejected"] == {"result": {"result_wire": 1}}
    with pytest.raises(ValueError, match="unknown result wire"):
        Transport(settings, swarm=SWARM, role="leader", node_id=0, result_wire="lz4")
