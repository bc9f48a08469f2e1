"""What a node checks in a well-formed message before it acts on it: its meaning in the mission.

The codec (`protocol.decode`) checks that a payload is a valid message; these checks say whether
it makes sense for this swarm and this mission. Each raises `DecodeError` with the `reason` that
names the faulty field, so the Transport counts the message as malformed (`rejected`:
{kind: {reason: n}} in the node's counters and the summary) and the node carries on. No node
acts on a field these checks have not seen.

- A patch request (follower): its scene is in the data set and is the scene of its frame
  (`first_scene + frame_id`), its grid and capture size are the mission's, its box is exactly the
  mission's cell `patch`, its GPS corners turn back into that box, and every participant is a
  member of the swarm.
- A refinement result (leader): it answers a frame the leader has flown (none from the future)
  and its maps have the mission's capture size.
- BN statistics (follower): from another member of the swarm. In the star topology (leader,
  `nodes/bn_hub.py`): from a participant of a frame whose statistics the leader still gathers.
- A BN aggregate (follower, the star topology): its contributors are members of the swarm, and
  other participants of that frame when the follower flew it.
- A call for BN statistics (follower, the star topology): of the frame whose statistics the
  follower holds, or of a frame it has yet to compute (a call for statistics already sent is
  refused).
- A follower's report (leader, at the end of the mission): in that follower's name, with counters
  of the shape the summary adds up (tallies of non-negative integers, per type, link and frame).

Frame ids have no window on the follower's side: a request or BN statistics of another frame
change nothing a later real message depends on (`nodes/follower.py`), and a frame's scene must
be in the data set, which bounds them.
"""

from __future__ import annotations

from skyseg_edge.config import MissionConfig
from skyseg_edge.data import Box
from skyseg_edge.protocol import BnAggregate, BnCall, BnStats, DecodeError, PatchRequest, RefinementResult
from skyseg_edge.protocol.codec import MAX_HEADER_BYTES
from skyseg_edge.protocol.compact import COMPACT_WIRE, PAPER_WIRE, max_frame_bytes
from skyseg_edge.protocol.messages import BN_BYTES_PER_CHANNEL, RESULT_BYTES_PER_PIXEL
from skyseg_edge.transport import keys
from skyseg_edge.world import World

#: Payload bytes beyond the data: the length prefix, the header (at most MAX_HEADER_BYTES) and
#: the data section's alignment.
_FRAMING_BYTES = MAX_HEADER_BYTES + 64


def payload_limits(world: World, bn_channels: int | None, wire: str = PAPER_WIRE) -> dict[str, int]:
    """The largest payload a real message of this mission has, per key kind: what the Transport
    refuses to copy beyond (`too_large`). A result carries the capture's labels and
    probabilities (in the compact `wire`, at most zstd's bound of their block); BN statistics a
    mean and a variance per channel of the follower model."""
    height, width = world.setup.follower_hw
    result_data = (max_frame_bytes((height, width)) if wire == COMPACT_WIRE
                   else height * width * RESULT_BYTES_PER_PIXEL)
    limits = {keys.RESULT: result_data + _FRAMING_BYTES}
    if bn_channels is not None:
        limits[keys.BNSTATS] = limits[keys.BNAGGREGATE] = bn_channels * BN_BYTES_PER_CHANNEL + _FRAMING_BYTES
    return limits


def _members(config: MissionConfig, ids: tuple[int, ...], field: str) -> None:
    outsiders = [i for i in ids if i not in config.follower_ids]
    if outsiders:
        raise DecodeError(f"{field} {outsiders} are not followers of this swarm "
                          f"(1..{config.followers})", reason=field)


def check_request(request: PatchRequest, world: World, config: MissionConfig) -> None:
    """A patch request's fields against the mission (module docstring); DecodeError if not.

    The box and its corners are checked last: they need the scene (read from the mission's scene
    cache, or generated without one).
    """
    if not 0 <= request.scene_index < len(world):
        raise DecodeError(f"scene {request.scene_index} is not in the {len(world)} scenes of the "
                          f"{config.split} split", reason="scene_index")
    if request.scene_index != config.first_scene + request.frame_id:
        raise DecodeError(f"frame {request.frame_id} flies over scene {config.first_scene + request.frame_id}, "
                          f"not {request.scene_index}", reason="frame_id")
    _members(config, request.participants, "participants")
    setup = world.setup
    if request.grid != setup.grid:
        raise DecodeError(f"grid {request.grid}, the mission's is {setup.grid}", reason="grid")
    if request.capture_hw != setup.follower_hw:
        raise DecodeError(f"capture {request.capture_hw}, the mission's is {setup.follower_hw}", reason="capture_hw")
    cell = world.cells(request.scene_index)[request.patch[0] * setup.grid[1] + request.patch[1]]
    if request.box != (cell.x0, cell.y0, cell.x1, cell.y1):
        raise DecodeError(f"box {request.box} is not cell {request.patch} {cell}", reason="box")
    try:
        flown = Box.from_gps(request.box_gps, world.scene(request.scene_index).geo)
    except ValueError as error:
        raise DecodeError(f"GPS corners are no box: {error}", reason="box_gps") from None
    if flown != world.box_over_the_wire(request.scene_index, cell):
        raise DecodeError(f"GPS corners lead to {flown}, not to cell {request.patch}", reason="box_gps")


def check_result(result: RefinementResult, world: World, *, frame_id: int) -> None:
    """A result's fields against the mission while the leader flies frame `frame_id`."""
    if result.frame_id > frame_id:
        raise DecodeError(f"result of frame {result.frame_id} while frame {frame_id} flies", reason="frame_id")
    if tuple(result.labels.shape) != world.setup.follower_hw:
        raise DecodeError(f"maps of {tuple(result.labels.shape)}, the mission's capture is "
                          f"{world.setup.follower_hw}", reason="shape")


def check_bnstats(stats: BnStats, config: MissionConfig, *, own_id: int) -> None:
    """BN statistics against the swarm, for follower `own_id`."""
    if stats.sender_id == own_id:
        raise DecodeError(f"BN statistics in the name of this follower ({own_id})", reason="sender_id")
    _members(config, (stats.sender_id,), "sender_id")


def check_bnaggregate(aggregate: BnAggregate, config: MissionConfig, *, participants: tuple[int, ...] | None) -> None:
    """The leader's BN aggregate against the swarm, for the follower it is addressed to;
    `participants`: those of the aggregate's frame, if this follower flew it."""
    _members(config, aggregate.contributors, "contributors")
    if participants is not None:
        strangers = sorted(set(aggregate.contributors) - set(participants))
        if strangers:
            raise DecodeError(f"contributors {strangers} did not fly frame {aggregate.frame_id} "
                              f"(participants {list(participants)})", reason="contributors")


def check_bncall(call: BnCall, *, held_frame: int | None, served_frame: int | None) -> None:
    """The leader's call for BN statistics, for the follower it is addressed to: `held_frame` is
    the frame whose statistics that follower holds for the call (None: it holds none),
    `served_frame` the last frame it computed (None: none yet)."""
    if call.frame_id == held_frame or served_frame is None or call.frame_id > served_frame:
        return
    raise DecodeError(f"a call for the BN statistics of frame {call.frame_id}, which this follower computed "
                      f"and sent already (its last frame {served_frame})", reason="frame_id")


_TALLY_FIELDS = ("messages", "data_bytes", "payload_bytes")


def _check_tallies(tallies: object, where: str) -> None:
    if not isinstance(tallies, dict):
        raise DecodeError(f"{where} is not an object", reason="counters")
    for name, tally in tallies.items():
        if not isinstance(tally, dict) or any(
                isinstance(tally.get(f), bool) or not isinstance(tally.get(f), int) or tally[f] < 0
                for f in _TALLY_FIELDS):
            raise DecodeError(f"{where}[{name!r}] is not a tally of non-negative integers {_TALLY_FIELDS}",
                              reason="counters")


def _check_counts(counts: object, where: str, depth: int) -> None:
    """{name: n} (depth 1) or {name: {name: n}} (depth 2) of non-negative integers."""
    if not isinstance(counts, dict):
        raise DecodeError(f"{where} is not an object", reason="counters")
    for name, value in counts.items():
        if depth > 1:
            _check_counts(value, f"{where}[{name!r}]", depth - 1)
        elif isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise DecodeError(f"{where}[{name!r}] is not a non-negative integer", reason="counters")


def check_report(follower_id: int, report: dict) -> None:
    """A follower's end-of-mission report (`FollowerNode.report`) as the leader reads it: named
    for the follower whose key it came on, and every counter the summary adds up well formed."""
    if report.get("node") != keys.node_name(keys.FOLLOWER, follower_id):
        raise DecodeError(f"report of {report.get('node')!r} on follower {follower_id}'s key", reason="node")
    for direction in ("sent", "received"):
        counted = report.get(direction)
        if not isinstance(counted, dict):
            raise DecodeError(f"no {direction} counters", reason="counters")
        for view in ("by_type", "by_link"):
            _check_tallies(counted.get(view), f"{direction}.{view}")
        for view in ("by_frame", "by_frame_link"):
            frames = counted.get(view)
            if not isinstance(frames, dict):
                raise DecodeError(f"{direction}.{view} is not an object", reason="counters")
            for frame, tallies in frames.items():
                _check_tallies(tallies, f"{direction}.{view}[{frame!r}]")
    _check_counts(report.get("malformed"), "malformed", 1)
    _check_counts(report.get("rejected"), "rejected", 2)
    if "zenoh_refused" in report:
        refused = report["zenoh_refused"]
        if not isinstance(refused, dict):
            raise DecodeError("zenoh_refused is not an object", reason="counters")
        _check_counts(refused.get("denied"), "zenoh_refused.denied", 1)
        _check_counts(refused.get("denied_by"), "zenoh_refused.denied_by", 1)
        _check_counts({"handshakes": refused.get("handshakes")}, "zenoh_refused", 1)
    frames = report.get("frames")
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
        raise DecodeError("frames is not a non-negative integer", reason="frames")
