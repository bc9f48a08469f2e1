"""`MissionRecorder`: one node's side of a mission as an MCAP file.

Two kinds of channels (`recording/schemas.py`):

- wire channels, one per key and direction (`sent` / `received`), topic = the Zenoh key: every
  payload exactly as it travelled, `log_time` when this node put it or its sample arrived (wall
  clock, ns), `publish_time` the sender's `sent_wall_ns` from the header (the sender's device
  stamp `sent_device_ms` is in the header too), metadata `key`, `direction`, `sender`,
  `receiver`, `recorded_by`. The Transport hands them over at its one boundary (`tap`);
  received samples are recorded as they enter the node's inbox (a sample the Transport refuses
  before copying it, `not_member` or `too_large`, is not);
- viewer channels (the leader only): per frame, the leader image, the coarse and the fused maps
  as PNG in the class palette, the selected cells as image annotations on the fused map, the
  frame's stage timings on both clocks and bytes per link, and the busy fraction of the
  leader's radio channels (`radio` of its frame record).

The callers only queue work: one background thread writes the file, so neither a Zenoh thread
nor the frame's path ever waits for a disk or a PNG encoder. The file is written as it goes
(chunks, no compression: the arrays are the paper's bytes and float32 probabilities hardly
compress); `close()` writes the index. A process killed before `close()` leaves a file without
its summary, whose messages a streaming reader (`mcap.stream_reader.StreamReader`) still reads
up to the last chunk written (chunks of 1 MiB; a result fills one alone).
"""

from __future__ import annotations

import base64
import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Sequence

import cv2
import msgpack
import numpy as np

from skyseg_edge.data import palette
from skyseg_edge.protocol.codec import MAX_HEADER_BYTES
from skyseg_edge.recording import schemas
from skyseg_edge.transport import keys

log = logging.getLogger(__name__)

#: Message type carried on each data key kind.
MSG_TYPE_OF_KIND = {keys.PATCH: "patch_request", keys.RESULT: "result", keys.BNSTATS: "bnstats",
                    keys.BNAGGREGATE: "bnaggregate", keys.BNCALL: "bncall"}
#: The install hint when `mcap` is missing.
INSTALL_HINT = "pip install 'skyseg-edge[record]'"


class RecordingUnavailable(RuntimeError):
    """The `mcap` package is not installed."""


def _timestamp(wall_ns: int) -> dict[str, int]:
    return {"sec": wall_ns // 1_000_000_000, "nsec": wall_ns % 1_000_000_000}


#: zlib level of the maps' PNGs: 1 encodes a 1200x800 map several times faster than the default
#: 3, and label maps compress well at any level.
PNG_LEVEL = 1
#: JPEG quality of the leader's capture (a photo: JPEG is a tenth of its PNG).
JPEG_QUALITY = 90


def _encoded(rgb: np.ndarray, image_format: str) -> bytes:
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if image_format == "png":
        encoded, data = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    else:
        encoded, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not encoded:
        raise ValueError(f"cannot encode a {image_format}")
    return data.tobytes()


def _map_colours(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """`colorize` through a lookup table: the maps of a frame the leader fused hold classes only."""
    lut = np.zeros((1, 256, 3), np.uint8)
    lut[0, :num_classes] = palette(num_classes)
    return cv2.LUT(cv2.cvtColor(labels.astype(np.uint8), cv2.COLOR_GRAY2RGB), lut)


def _colour(rgb: Sequence[int], alpha: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0] / 255, "g": rgb[1] / 255, "b": rgb[2] / 255, "a": alpha}


def _header_of(payload: bytes) -> dict:
    """The payload's msgpack header, or {} if it has none (garbage travels too)."""
    try:
        unpacker = msgpack.Unpacker(raw=False)
        unpacker.feed(payload[:MAX_HEADER_BYTES])
        header = unpacker.unpack()
    except Exception:  # anything msgpack raises on garbage: the payload is still recorded
        return {}
    return header if isinstance(header, dict) else {}


class MissionRecorder:
    """Writes one node's recording to `path` (module docstring). Thread-safe; `close()` it."""

    def __init__(self, path: str | Path, *, node: str, swarm: str, mission: dict | None = None):
        try:
            from mcap.writer import CompressionType, Writer
        except ImportError:
            raise RecordingUnavailable(f"recording needs the mcap package: {INSTALL_HINT}") from None
        from skyseg_edge import __version__

        self.path = Path(path)
        self.node = node
        self.swarm = swarm
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        self._writer.start(profile="", library=f"skyseg-edge {__version__}")
        self._writer.add_metadata(schemas.MISSION_METADATA, {
            "node": node, "swarm": swarm, "mission": json.dumps(mission or {}, default=str)})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._sequence: dict[int, int] = {}
        #: Messages written per wire channel's message type and direction, for the tests and the log.
        self.counts: dict[tuple[str, str], int] = {}
        self.error: str | None = None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self._closed = False

    # -- what the node and its Transport hand over (queued, never blocks) ------------------

    def wire(self, direction: str, key: str, payload: bytes, wall_ns: int) -> None:
        """A payload this node sent (`SENT`) or received (`RECEIVED`) on `key` at `wall_ns`:
        the Transport's tap."""
        self._queue.put((self._write_wire, (direction, key, payload, wall_ns)))

    def frame(self, record: dict, image: np.ndarray, coarse: np.ndarray, fused: np.ndarray,
              cells: Sequence[tuple[int, tuple[int, int, int, int], bool, tuple[int, int, int]]],
              num_classes: int) -> None:
        """The leader's frame: its record (`frames.jsonl`), the leader image (H, W, 3) uint8
        RGB, the coarse and fused label maps (h, w) / (H', W'), and the selected cells as
        (follower id, box on the fused map (x0, y0, x1, y1), arrived, RGB colour)."""
        self._queue.put((self._write_frame, (record, image, coarse, fused, list(cells), num_classes, time.time_ns())))

    def close(self) -> None:
        """Write what is queued and the file's index; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        try:
            self._writer.finish()
        finally:
            self._file.close()
        if self.error:
            log.error("the recording %s is incomplete: %s", self.path, self.error)

    def __enter__(self) -> MissionRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- the writer thread -----------------------------------------------------------------

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            write, args = item
            if self.error:
                continue
            try:
                write(*args)
            except Exception as error:  # a full disk: the mission flies on, the recording stops
                self.error = f"{type(error).__name__}: {error}"
                log.error("recording to %s stopped: %s", self.path, self.error)

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name=name, encoding=encoding, data=data)
        return self._schemas[name]

    def _channel(self, topic: str, direction: str, make) -> int:
        channel = self._channels.get((topic, direction))
        if channel is None:
            schema_id, encoding, metadata = make()
            channel = self._writer.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id,
                                                    metadata=metadata)
            self._channels[(topic, direction)] = channel
        return channel

    def _add(self, channel: int, log_time: int, data: bytes, publish_time: int) -> None:
        sequence = self._sequence.get(channel, 0)
        self._sequence[channel] = sequence + 1
        self._writer.add_message(channel_id=channel, log_time=log_time, data=data, publish_time=publish_time,
                                 sequence=sequence)

    def _write_wire(self, direction: str, key: str, payload: bytes, wall_ns: int) -> None:
        parsed = keys.parse_key(key)
        msg_type = MSG_TYPE_OF_KIND[parsed.kind]

        def make():
            schema_id = self._schema(schemas.WIRE_SCHEMA_NAMES[msg_type], schemas.WIRE_ENCODING,
                                     schemas.wire_schema(msg_type))
            sender_role = keys.LEADER if parsed.kind in keys.FROM_LEADER else keys.FOLLOWER
            receiver = keys.LEADER if parsed.kind == keys.RESULT else keys.node_name(keys.FOLLOWER, parsed.ids[0])
            return schema_id, schemas.WIRE_ENCODING, {
                "key": key, "direction": direction, "msg_type": msg_type, "recorded_by": self.node,
                "sender": keys.node_name(sender_role, parsed.sender_id), "receiver": receiver}

        channel = self._channel(key, direction, make)
        sent_wall_ns = _header_of(payload).get("sent_wall_ns")
        publish_time = sent_wall_ns if isinstance(sent_wall_ns, int) and 0 <= sent_wall_ns < 2**64 else wall_ns
        self._add(channel, wall_ns, payload, publish_time)
        self.counts[(msg_type, direction)] = self.counts.get((msg_type, direction), 0) + 1

    def _viewer(self, topic: str, log_time: int, message: dict) -> None:
        schema = schemas.VIEWER_SCHEMAS[topic]

        def make():
            schema_id = self._schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            return schema_id, "json", {"recorded_by": self.node}

        self._add(self._channel(topic, "viewer", make), log_time, json.dumps(message).encode(), log_time)

    def _write_frame(self, record, image, coarse, fused, cells, num_classes, wall_ns) -> None:
        stamp = _timestamp(wall_ns)
        for topic, frame_of_reference, rgb, image_format in (
                (schemas.IMAGE_TOPIC, "leader_camera", image, "jpeg"),
                (schemas.COARSE_TOPIC, "leader_camera", _map_colours(coarse, num_classes), "png"),
                (schemas.FUSED_TOPIC, "fused_map", _map_colours(fused, num_classes), "png")):
            self._viewer(topic, wall_ns, {"timestamp": stamp, "frame_id": frame_of_reference, "format": image_format,
                                          "data": base64.b64encode(_encoded(rgb, image_format)).decode("ascii")})
        points, texts = [], []
        for follower_id, (x0, y0, x1, y1), arrived, rgb in cells:
            points.append({"timestamp": stamp, "type": schemas.LINE_LOOP,
                           "points": [{"x": x0, "y": y0}, {"x": x1, "y": y0}, {"x": x1, "y": y1}, {"x": x0, "y": y1}],
                           "outline_color": _colour(rgb), "outline_colors": [], "fill_color": _colour(rgb, 0.0),
                           "thickness": 4.0 if arrived else 1.0})
            texts.append({"timestamp": stamp, "position": {"x": x0 + 6, "y": y0 + 24},
                          "text": f"F{follower_id}" + ("" if arrived else " missing"), "font_size": 20.0,
                          "text_color": _colour(rgb), "background_color": _colour((0, 0, 0), 0.6)})
        self._viewer(schemas.CELLS_TOPIC, wall_ns, {"circles": [], "points": points, "texts": texts})
        links = [{"link": link, "direction": direction, "messages": tally["messages"],
                  "payload_bytes": tally["payload_bytes"]}
                 for direction, views in record.get("leader_bytes", {}).items()
                 for link, tally in views.get("by_link", {}).items()]
        self._viewer(schemas.TIMINGS_TOPIC, wall_ns, {
            "frame": record["frame"], "scene_index": record["scene_index"], "degraded": record["degraded"],
            "miou": record["miou"], "followers_alive": record["followers_alive"],
            "stages": [{"stage": stage, "wall_ms": t["wall_ms"], "device_ms": t["device_ms"]}
                       for stage, t in record["stages"].items()],
            "links": links})
        if record.get("radio"):
            self._viewer(schemas.RADIO_TOPIC, wall_ns, {"frame": record["frame"], **record["radio"]})
