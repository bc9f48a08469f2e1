"""An outsider on a swarm's Zenoh domain putting mutated SkySeg messages on its data keys.

usage: python -m bench.fuzz_injector --swarm S --endpoint E --followers N --per-kind K --seed SEED
                                     --report PATH [--stop-file PATH] [--rate PUTS_PER_S]

It opens a raw `zenoh.open` session (multicast scouting off, loopback only, like
tests/garbage_injector.py), listens to the swarm's real traffic (remote samples only) to learn
the current frame, cells, participants, BN layout and result sizes, and puts at least K inputs
on each key kind, each on a key some node subscribes to at that moment (`patch`, `result`, `bnstats`). Every input starts from a real message built
with `skyseg_edge.protocol` (the latest one seen, or a plausible one), then mutated: one field
(ids, frame ids, scene index, box, GPS corners, grid, patch, capture size, deadline,
participants, timings, array shapes and values, layout fingerprint), the header (schema, type,
swarm, sender, times, array descriptors, extra or missing fields), or the bytes (truncation,
bit flips, trailing bytes). It writes PATH (JSON: inputs per kind and per mutation) when done or
when PATH's stop file appears.
"""

from __future__ import annotations

import argparse
import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from skyseg_edge.protocol import BnStats, DecodeError, PatchRequest, RefinementResult, decode, encode
from skyseg_edge.transport import ZenohSettings, keys, loopback_endpoint

KINDS = (keys.PATCH, keys.RESULT, keys.BNSTATS)
#: Share of result inputs that carry full-size arrays (the rest are small, so the flood stays
#: far below the loopback's capacity).
FULL_SIZE_SHARE = 0.05
BIG = 2**62


class Observed:
    """The latest real messages seen on the swarm's keys."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.requests: dict[int, PatchRequest] = {}
        self.results: dict[int, RefinementResult] = {}
        self.bnstats: dict[int, BnStats] = {}
        self.seen = {kind: 0 for kind in KINDS}

    def take(self, sample: zenoh.Sample) -> None:
        try:
            kind = keys.parse_key(str(sample.key_expr)).kind
            envelope = decode(sample.payload.to_bytes())
        except (ValueError, DecodeError):
            return
        message = envelope.message
        with self.lock:
            self.seen[kind] = self.seen.get(kind, 0) + 1
            if isinstance(message, PatchRequest):
                self.requests[message.follower_id] = message
            elif isinstance(message, RefinementResult):
                self.results[message.follower_id] = RefinementResult(
                    frame_id=message.frame_id, follower_id=message.follower_id, patch=message.patch,
                    labels=np.array(message.labels), probabilities=np.array(message.probabilities),
                    timings_ms=dict(message.timings_ms))
            elif isinstance(message, BnStats):
                self.bnstats[message.sender_id] = BnStats(
                    frame_id=message.frame_id, sender_id=message.sender_id,
                    layout_fingerprint=message.layout_fingerprint, means=np.array(message.means),
                    variances=np.array(message.variances))


def _request(follower: int, followers: int, seen: PatchRequest | None) -> PatchRequest:
    if seen is not None:
        return seen
    return PatchRequest(frame_id=0, follower_id=follower, scene_index=0, patch=(0, 0), grid=(2, 2),
                        box=(0, 0, 200, 150), box_gps=((45.0, 7.0), (45.0, 7.001), (44.999, 7.001), (44.999, 7.0)),
                        capture_hw=(300, 400), deadline_device_ms=1000.0,
                        participants=tuple(range(1, followers + 1)))


def _result(follower: int, seen_request: PatchRequest | None, seen: RefinementResult | None, rng,
            full: bool) -> RefinementResult:
    frame = seen_request.frame_id if seen_request else 0
    patch = seen_request.patch if seen_request else (0, 0)
    hw = (seen.hw if seen is not None else (300, 400)) if full else (int(rng.integers(1, 9)), int(rng.integers(1, 9)))
    timings = dict(seen.timings_ms) if seen is not None else {
        f"{stage}_{clock}_ms": 1.0 for stage in ("request_transit", "follower_capture", "follower_inference",
                                                 "follower_postprocess") for clock in ("wall", "device")}
    labels = rng.integers(0, 10, hw).astype(np.int16)
    return RefinementResult(frame_id=frame, follower_id=follower, patch=patch, labels=labels,
                            probabilities=rng.random(hw, dtype=np.float32), timings_ms=timings)


def _bnstats(sender: int, seen: BnStats | None, frame: int, rng) -> BnStats:
    if seen is not None:
        return BnStats(frame_id=frame, sender_id=sender, layout_fingerprint=seen.layout_fingerprint,
                       means=seen.means, variances=seen.variances)
    channels = 17_872
    return BnStats(frame_id=frame, sender_id=sender, layout_fingerprint="0" * 16,
                   means=rng.normal(size=channels).astype(np.float16),
                   variances=rng.random(channels).astype(np.float16))


def _split(payload: bytes) -> tuple[dict, bytes]:
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
    unpacker.feed(payload[:8192])
    header = unpacker.unpack()
    end = unpacker.tell()
    return header, payload[end + (-end % 8):]


def _join(header: dict, data: bytes) -> bytes:
    packed = msgpack.packb(header)
    return packed + bytes(-len(packed) % 8) + data


def _odd_number(rng) -> object:
    return [-1, 0, 1, BIG, -BIG, 2**63 - 1, -(2**63), 1e308, -1e308, math.inf, -math.inf, math.nan, 0.5, "7",
            None, True, [], {}, 2**31, 10**9][int(rng.integers(0, 20))]


def _odd_value(rng, like: object) -> object:
    """A wrong or extreme value for a field that holds `like`."""
    choice = int(rng.integers(0, 4))
    if choice == 0:
        return _odd_number(rng)
    if isinstance(like, (list, tuple)) and like:
        items = list(like)
        how = int(rng.integers(0, 5))
        if how == 0:
            return items[:-1]
        if how == 1:
            return items + items[:1]
        if how == 2:
            return [_odd_number(rng) if isinstance(x, (int, float)) else _odd_value(rng, x) for x in items]
        if how == 3:
            return items[::-1]
        return [x * int(rng.integers(2, 1000)) if isinstance(x, (int, float)) and not isinstance(x, bool) else x
                for x in items]
    if isinstance(like, (int, float)) and not isinstance(like, bool):
        return like + [-1, 1, 2, -2, 1000, -1000, 10**6][int(rng.integers(0, 7))]
    if isinstance(like, str):
        return [like + "x", "", like[:-1], "\u00e9" * 200, like.upper()][int(rng.integers(0, 5))]
    return _odd_number(rng)


def _pick(rng, choices: list) -> object:
    return choices[int(rng.integers(0, len(choices)))]


def _replaced(label: str, field: str, value) -> Callable:
    """A header mutation: `field` set to `value(rng, its old value)`."""

    def mutate(rng, header: dict, data: bytes) -> tuple[str, bytes]:
        header[field] = value(rng, header[field] if field in header else None)
        return label, _join(header, data)

    return mutate


def _extra_field(rng, header: dict, data: bytes) -> tuple[str, bytes]:
    header[_pick(rng, ["extra", "body2", ""])] = 1
    return "header_extra_field", _join(header, data)


def _missing_field(rng, header: dict, data: bytes) -> tuple[str, bytes]:
    header.pop(_pick(rng, list(header)))
    return "header_missing_field", _join(header, data)


def _array_field(rng, header: dict, data: bytes) -> tuple[str, bytes] | None:
    if not header.get("arrays"):
        return None
    descriptor = header["arrays"][_pick(rng, list(header["arrays"]))]
    field = _pick(rng, ["dtype", "shape", "offset", "nbytes"])
    descriptor[field] = _odd_value(rng, descriptor[field])
    return f"arrays_{field}", _join(header, data)


def _body_field(rng, header: dict, data: bytes) -> tuple[str, bytes] | None:
    if not (isinstance(header.get("body"), dict) and header["body"]):
        return None
    name = _pick(rng, list(header["body"]))
    header["body"][name] = _odd_value(rng, header["body"][name])
    return f"body_{name}", _join(header, data)


def _header_only(rng, header: dict, data: bytes) -> tuple[str, bytes]:
    return "header_only", _join(header, b"")


def _data_doubled(rng, header: dict, data: bytes) -> tuple[str, bytes]:
    return "data_doubled", _join(header, data + data)


#: Mutations of a message's header: each takes (rng, header, data) and returns (label, payload),
#: or None where it does not apply to this message.
HEADER_MUTATIONS: list[Callable] = [
    _replaced("header_schema", "schema_version", _odd_value),
    _replaced("header_msg_type", "msg_type", lambda rng, _: _pick(rng, ["result", "patch_request", "bnstats", "",
                                                                         "x" * 100])),
    _replaced("header_swarm", "swarm", _odd_value),
    _replaced("header_sender", "sender", lambda rng, _: _pick(rng, ["leader", "follower-1", "follower-99", "",
                                                                     "x" * 500])),
    _replaced("header_sent_device_ms", "sent_device_ms", lambda rng, _: _odd_number(rng)),
    _replaced("header_sent_wall_ns", "sent_wall_ns", lambda rng, _: _odd_number(rng)),
    _replaced("header_frame_id", "frame_id", lambda rng, _: _odd_number(rng)),
    _extra_field,
    _missing_field,
    _array_field,
    _body_field,
    _replaced("body_not_a_map", "body", lambda rng, _: _odd_number(rng)),
    _header_only,
    _data_doubled,
]


class Mutator:
    """Mutations of real messages (module docstring); each returns (name, payload)."""

    def __init__(self, swarm: str, followers: int, rng: np.random.Generator, observed: Observed):
        self.swarm, self.followers, self.rng, self.observed = swarm, followers, rng, observed

    # -- field mutations, through the message constructors (valid messages with wrong content) --

    def patch_fields(self, base: PatchRequest) -> tuple[str, PatchRequest, dict]:
        rng, n = self.rng, self.followers
        f = base.follower_id
        options = [
            ("frame_next", dict(frame_id=base.frame_id + 1)),
            ("frame_far_future", dict(frame_id=base.frame_id + int(rng.integers(2, 10**6)))),
            ("frame_huge", dict(frame_id=BIG)),
            ("frame_past", dict(frame_id=max(0, base.frame_id - int(rng.integers(1, 5))))),
            ("frame_negative", dict(frame_id=-int(rng.integers(1, 10**6)))),
            ("scene_negative", dict(scene_index=-int(rng.integers(1, 10**6)))),
            ("scene_out_of_range", dict(scene_index=base.scene_index + int(rng.integers(10**3, 10**9)))),
            ("scene_huge", dict(scene_index=BIG)),
            ("patch_other_cell", dict(patch=(int(rng.integers(0, base.grid[0])), int(rng.integers(0, base.grid[1]))))),
            ("grid_large", dict(grid=(64, 64), patch=(int(rng.integers(0, 64)), int(rng.integers(0, 64))))),
            ("grid_one", dict(grid=(1, 1), patch=(0, 0))),
            ("box_outside", dict(box=(10**6, 10**6, 10**6 + 100, 10**6 + 100))),
            ("box_negative", dict(box=(-500, -500, -100, -100))),
            ("box_one_pixel", dict(box=(0, 0, 1, 1))),
            ("box_huge", dict(box=(0, 0, 2**40, 2**40))),
            ("gps_far_away", dict(box_gps=tuple((float(-lat), float(lon) + 170.0 - (360.0 if lon > 10 else 0.0))
                                                for lat, lon in base.box_gps))),
            ("gps_degenerate", dict(box_gps=(base.box_gps[0],) * 4)),
            ("gps_poles", dict(box_gps=((90.0, -180.0), (90.0, 180.0), (-90.0, 180.0), (-90.0, -180.0)))),
            ("gps_tiny", dict(box_gps=tuple((lat + 1e-9 * i, lon) for i, (lat, lon) in enumerate(base.box_gps)))),
            ("capture_one_pixel", dict(capture_hw=(1, 1))),
            # Far larger than asked for, yet within the decoder's limit (4096x4096, which is not
            # sent: a follower's model at that size would need minutes and gigabytes here).
            ("capture_large", dict(capture_hw=(1200, 1600))),
            ("capture_thin", dict(capture_hw=(4096, 1))),
            ("deadline_zero", dict(deadline_device_ms=0.0)),
            ("deadline_huge", dict(deadline_device_ms=1e300)),
            ("participants_none", dict(participants=())),
            ("participants_alone", dict(participants=(f,))),
            ("participants_strangers", dict(participants=tuple(sorted({f, *range(n + 1, n + 1 + int(rng.integers(1, 200)))})))),
            ("participants_negative", dict(participants=(f, -1))),
            ("participants_max", dict(participants=tuple(sorted({f, *range(0, 255)}))[:256])),
            ("follower_other", dict(follower_id=(f % n) + 1, participants=())),
        ]
        name, changes = options[int(rng.integers(0, len(options)))]
        return _apply(name, base, changes)

    def result_fields(self, base: RefinementResult, full: bool) -> tuple[str, RefinementResult, dict]:
        rng = self.rng
        hw = base.hw
        options = [
            ("as_sent", {}),
            ("no_timings", dict(timings_ms={})),
            ("timings_partial", dict(timings_ms=dict(list(base.timings_ms.items())[:2]))),
            ("timings_huge", dict(timings_ms={k: 1e300 for k in base.timings_ms})),
            ("timings_inf", dict(timings_ms={k: math.inf for k in base.timings_ms})),
            ("timings_foreign", dict(timings_ms={f"stage{i}_wall_ms": 1.0 for i in range(32)})),
            ("frame_next", dict(frame_id=base.frame_id + 1)),
            ("frame_past", dict(frame_id=base.frame_id - 1)),
            ("frame_huge", dict(frame_id=BIG)),
            ("frame_negative", dict(frame_id=-5)),
            ("patch_other", dict(patch=((base.patch[0] + 1) % 2, base.patch[1]))),
            ("patch_off_grid", dict(patch=(99, 99))),
            ("patch_negative", dict(patch=(-1, -1))),
            ("follower_other", dict(follower_id=base.follower_id + 1)),
            ("follower_zero", dict(follower_id=0)),
            ("shape_transposed", dict(labels=np.ascontiguousarray(base.labels.T),
                                      probabilities=np.ascontiguousarray(base.probabilities.T))),
            ("shape_one_pixel", dict(labels=np.zeros((1, 1), np.int16), probabilities=np.ones((1, 1), np.float32))),
            ("shape_thin", dict(labels=np.zeros((1, 4096), np.int16), probabilities=np.ones((1, 4096), np.float32))),
            ("shape_wrong", dict(labels=np.zeros((hw[0] + 1, hw[1] + 3), np.int16),
                                 probabilities=np.ones((hw[0] + 1, hw[1] + 3), np.float32))),
            ("labels_out_of_range", dict(labels=np.full(hw, 9999, np.int16))),
            ("labels_negative", dict(labels=np.full(hw, -1, np.int16))),
            ("labels_edge_class", dict(labels=np.full(hw, 9, np.int16))),
            ("probabilities_nan", dict(probabilities=np.full(hw, np.nan, np.float32))),
            ("probabilities_inf", dict(probabilities=np.full(hw, np.inf, np.float32))),
            ("probabilities_above_one", dict(probabilities=np.full(hw, 1.5, np.float32))),
            ("probabilities_zero", dict(probabilities=np.zeros(hw, np.float32))),
        ]
        name, changes = options[int(rng.integers(0, len(options)))]
        return _apply(name, base, changes)

    def bnstats_fields(self, base: BnStats) -> tuple[str, BnStats, dict]:
        rng = self.rng
        c = base.channels
        options = [
            ("as_sent", {}),
            ("frame_next", dict(frame_id=base.frame_id + 1)),
            ("frame_future", dict(frame_id=base.frame_id + int(rng.integers(2, 10**6)))),
            ("frame_huge", dict(frame_id=BIG)),
            ("frame_negative", dict(frame_id=-int(rng.integers(1, 100)))),
            ("sender_other", dict(sender_id=base.sender_id % self.followers + 1)),
            ("sender_stranger", dict(sender_id=self.followers + int(rng.integers(1, 100)))),
            ("fingerprint_other", dict(layout_fingerprint="f" * 16)),
            ("fingerprint_empty", dict(layout_fingerprint="")),
            ("channels_fewer", dict(means=base.means[:-1], variances=base.variances[:-1])),
            ("channels_more", dict(means=np.zeros(c + 1, np.float16), variances=np.ones(c + 1, np.float16))),
            ("channels_one", dict(means=np.zeros(1, np.float16), variances=np.ones(1, np.float16))),
            ("means_inf", dict(means=np.full(c, np.inf, np.float16))),
            ("means_nan", dict(means=np.full(c, np.nan, np.float16))),
            ("means_max", dict(means=np.full(c, 65504, np.float16))),
            ("variances_zero", dict(variances=np.zeros(c, np.float16))),
            ("variances_negative", dict(variances=np.full(c, -1, np.float16))),
            ("variances_max", dict(variances=np.full(c, 65504, np.float16))),
            ("variances_tiny", dict(variances=np.full(c, 6e-8, np.float16))),
        ]
        name, changes = options[int(rng.integers(0, len(options)))]
        return _apply(name, base, changes)

    # -- header and byte mutations ------------------------------------------------------------

    def header(self, payload: bytes) -> tuple[str, bytes]:
        """One of `HEADER_MUTATIONS` of the payload's header (its data doubled where the chosen
        one does not apply)."""
        header, data = _split(payload)
        mutate = HEADER_MUTATIONS[int(self.rng.integers(0, len(HEADER_MUTATIONS)))]
        return mutate(self.rng, header, data) or _data_doubled(self.rng, header, data)

    def bytes_level(self, payload: bytes) -> tuple[str, bytes]:
        rng = self.rng
        choice = int(rng.integers(0, 5))
        if choice == 0 and len(payload) > 1:
            return "truncated", payload[: int(rng.integers(0, len(payload)))]
        if choice == 1:
            mutable = bytearray(payload)
            for _ in range(int(rng.integers(1, 9))):
                i = int(rng.integers(0, min(len(mutable), 2048)))  # the header and the first data bytes
                mutable[i] ^= 1 << int(rng.integers(0, 8))
            return "bit_flips_header", bytes(mutable)
        if choice == 2:
            mutable = bytearray(payload)
            for _ in range(int(rng.integers(1, 33))):
                i = int(rng.integers(0, len(mutable)))
                mutable[i] ^= 1 << int(rng.integers(0, 8))
            return "bit_flips_anywhere", bytes(mutable)
        if choice == 3:
            return "trailing_bytes", payload + rng.bytes(int(rng.integers(1, 64)))
        return "random_bytes", rng.bytes(int(rng.integers(0, 256)))

    # -- one input per kind ----------------------------------------------------------------

    def _wrap(self, message, sender: str) -> bytes:
        return encode(message, swarm=self.swarm, sender=sender, sent_device_ms=float(self.rng.uniform(0, 1e5)))

    def _finish(self, name: str, payload: bytes) -> tuple[str, bytes]:
        layer = self.rng.random()
        if layer < 0.6:
            return name, payload
        how, payload = self.header(payload) if layer < 0.8 else self.bytes_level(payload)
        return f"{name}+{how}", payload

    def key(self, kind: str, follower: int) -> str:
        """The key an input of `kind` for (or, for results, from) `follower` goes on."""
        if kind == keys.PATCH:
            return keys.patch_key(self.swarm, follower)
        if kind == keys.RESULT:
            return keys.result_key(self.swarm, follower)
        return keys.bnstats_key(self.swarm, follower, self.peer_of(follower))

    def peer_of(self, to: int) -> int:
        return to % self.followers + 1 if self.followers > 1 else to + 1

    def make(self, kind: str, follower: int) -> tuple[str, bytes]:
        return {keys.PATCH: self.patch, keys.RESULT: self.result, keys.BNSTATS: self.bnstats}[kind](follower)

    def patch(self, follower: int) -> tuple[str, bytes]:
        with self.observed.lock:
            seen = self.observed.requests.get(follower)
        name, message, raw = self.patch_fields(_request(follower, self.followers, seen))
        return self._finish(f"patch.{name}", _with_header_changes(self._wrap(message, "leader"), raw))

    def result(self, follower: int) -> tuple[str, bytes]:
        with self.observed.lock:
            request, seen = self.observed.requests.get(follower), self.observed.results.get(follower)
        full = self.rng.random() < FULL_SIZE_SHARE
        base = _result(follower, request, seen, self.rng, full)
        name, message, raw = self.result_fields(base, full)
        return self._finish(f"result.{'full' if full else 'small'}.{name}",
                            _with_header_changes(self._wrap(message, f"follower-{follower}"), raw))

    def bnstats(self, to: int) -> tuple[str, bytes]:
        sender = self.peer_of(to)
        with self.observed.lock:
            seen = self.observed.bnstats.get(sender) or next(iter(self.observed.bnstats.values()), None)
            request = self.observed.requests.get(to)
        frame = request.frame_id if request is not None else 0
        name, message, raw = self.bnstats_fields(_bnstats(sender, seen, frame, self.rng))
        return self._finish(f"bnstats.{name}", _with_header_changes(self._wrap(message, f"follower-{sender}"), raw))


def _apply(name: str, base, changes: dict):
    """(name, message, header changes): the changed message if its constructor takes the changes,
    else the message as it was and the changes to write into its header (frame id, body fields)."""
    import dataclasses

    try:
        return name, (dataclasses.replace(base, **changes) if changes else base), {}
    except (TypeError, ValueError):
        arrays = set(getattr(base, "ARRAYS", {}))
        if arrays & set(changes):
            return name + "_refused", base, {}
        return name + "_in_header", base, changes


def _with_header_changes(payload: bytes, changes: dict) -> bytes:
    if not changes:
        return payload
    header, data = _split(payload)
    for field, value in changes.items():
        if field == "frame_id":
            header["frame_id"] = value
        else:
            header["body"][field] = [list(v) if isinstance(v, tuple) else v for v in value] \
                if isinstance(value, tuple) else value
    return _join(header, data)


#: With --frames-file, every input is sent by the time this share of the frames is written.
SPREAD_SHARE = 0.6
_frames_seen = {"at": 0.0, "count": 0}


def _allowed(args, total: int) -> float:
    """How many inputs may be out by now: in step with the frames written (SPREAD_SHARE)."""
    now = time.monotonic()
    if now - _frames_seen["at"] > 0.25:
        try:
            _frames_seen["count"] = args.frames_file.read_bytes().count(b"\n")
        except OSError:
            pass
        _frames_seen["at"] = now
    return total * min(1.0, (_frames_seen["count"] + 1) / max(1.0, SPREAD_SHARE * args.frames))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzz_injector")
    parser.add_argument("--swarm", required=True)
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--followers", type=int, required=True)
    parser.add_argument("--per-kind", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--stop-file", type=Path)
    parser.add_argument("--rate", type=float, default=1500.0, help="puts per second at most, all kinds")
    parser.add_argument("--frames-file", type=Path, help="the leader's frames.jsonl: spread the inputs over the mission")
    parser.add_argument("--frames", type=int, default=0, help="the mission's frames (with --frames-file)")
    args = parser.parse_args(argv)
    settings = ZenohSettings(connect=(args.endpoint,), listen=(loopback_endpoint(0),))
    session = zenoh.open(settings.to_zenoh_config())
    observed = Observed()
    subscribers = [session.declare_subscriber(f"{keys.validate_swarm(args.swarm)}/{kind}/**", observed.take,
                                              allowed_origin=zenoh.Locality.REMOTE) for kind in KINDS]
    rng = np.random.default_rng(args.seed)
    mutator = Mutator(args.swarm, args.followers, rng, observed)
    publishers = {(kind, f): session.declare_publisher(mutator.key(kind, f))
                  for kind in KINDS for f in range(1, args.followers + 1)}
    tried = {kind: 0 for kind in KINDS}
    by_mutation: dict[str, int] = {}
    errors: dict[str, int] = {}
    waiting: dict[str, int] = {}
    started = time.monotonic()
    stopped_early = False
    try:
        while min(tried.values()) < args.per_kind:
            if args.stop_file is not None and args.stop_file.exists():
                stopped_early = True
                break
            for kind in KINDS:
                if tried[kind] >= args.per_kind:
                    continue
                # Only keys a node subscribes to now: an input nobody receives tries nothing.
                live = [f for f in range(1, args.followers + 1) if publishers[kind, f].matching_status.matching]
                if not live:
                    waiting[kind] = waiting.get(kind, 0) + 1
                    continue
                follower = live[int(rng.integers(0, len(live)))]
                try:
                    name, payload = mutator.make(kind, follower)
                except Exception as error:  # a mutation the protocol refuses to build
                    errors[type(error).__name__] = errors.get(type(error).__name__, 0) + 1
                    continue
                publishers[kind, follower].put(payload)
                tried[kind] += 1
                by_mutation[name] = by_mutation.get(name, 0) + 1
            if waiting and not any(publisher.matching_status.matching for publisher in publishers.values()):
                time.sleep(0.05)
            total = sum(tried.values())
            ahead_s = total / args.rate - (time.monotonic() - started)
            if ahead_s > 0:
                time.sleep(ahead_s)
            while args.frames_file is not None and total >= _allowed(args, 3 * args.per_kind):
                if args.stop_file is not None and args.stop_file.exists():
                    break
                time.sleep(0.1)
            if total % 3000 < 3:
                print(f"tried {tried}", flush=True)
    finally:
        for declared in [*subscribers, *publishers.values()]:
            declared.undeclare()
        session.close()
        with observed.lock:
            seen = dict(observed.seen)
        args.report.write_text(json.dumps({
            "tried": tried, "by_mutation": dict(sorted(by_mutation.items())), "build_errors": errors, "rounds_without_subscriber": waiting,
            "real_messages_seen": seen, "stopped_early": stopped_early,
            "wall_s": round(time.monotonic() - started, 1)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
