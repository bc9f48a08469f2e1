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
- BN statistics (follower): from another member of the swarm.

Frame ids have no window on the follower's side: a request or BN statistics of another frame
change nothing a later real message depends on (`nodes/follower.py`), and a frame's scene must
be in the data set, which bounds them.
"""

from __future__ import annotations

from skyseg_edge.config import MissionConfig
from skyseg_edge.data import Box
from skyseg_edge.protocol import BnStats, DecodeError, PatchRequest, RefinementResult
from skyseg_edge.protocol.codec import MAX_HEADER_BYTES
from skyseg_edge.protocol.messages import BN_BYTES_PER_CHANNEL, RESULT_BYTES_PER_PIXEL
from skyseg_edge.transport import keys
from skyseg_edge.world import World

#: Payload bytes beyond the data: the length prefix, the header (at most MAX_HEADER_BYTES) and
#: the data section's alignment.
_FRAMING_BYTES = MAX_HEADER_BYTES + 64


def payload_limits(world: World, bn_channels: int | None) -> dict[str, int]:
    """The largest payload a real message of this mission has, per key kind: what the Transport
    refuses to copy beyond (`too_large`). A result carries the capture's labels and
    probabilities; BN statistics a mean and a variance per channel of the follower model."""
    height, width = world.setup.follower_hw
    limits = {keys.RESULT: height * width * RESULT_BYTES_PER_PIXEL + _FRAMING_BYTES}
    if bn_channels is not None:
        limits[keys.BNSTATS] = bn_channels * BN_BYTES_PER_CHANNEL + _FRAMING_BYTES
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
