"""Reading a recording back: its mission metadata, its wire messages in the order they were
logged (what `skyseg-edge replay` republishes and the tests decode) and its viewer channels."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from skyseg_edge.recording import schemas
from skyseg_edge.recording.recorder import INSTALL_HINT, RecordingUnavailable


class RecordingError(ValueError):
    """A file that is not a readable recording; the message says why."""


@dataclass(frozen=True)
class WireMessage:
    """One payload as it travelled, as a node recorded it."""

    key: str
    direction: str
    msg_type: str
    sender: str
    receiver: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int


class Recording:
    """An MCAP recording of one node (`recording/recorder.py`)."""

    def __init__(self, path: str | Path):
        try:
            from mcap.reader import make_reader
        except ImportError:
            raise RecordingUnavailable(f"reading a recording needs the mcap package: {INSTALL_HINT}") from None
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")
        except OSError as error:
            raise RecordingError(f"cannot open {self.path}: {error.strerror}") from None
        try:
            self._reader = make_reader(self._file)
            metadata = {record.name: record.metadata for record in self._reader.iter_metadata()}
        except Exception as error:  # mcap raises its own types for a file that is not MCAP or is torn
            self._file.close()
            raise RecordingError(f"{self.path} is not a readable MCAP recording: {type(error).__name__}: {error}") from None
        mission = metadata.get(schemas.MISSION_METADATA)
        if mission is None:
            self._file.close()
            raise RecordingError(f"{self.path} is an MCAP file but no skyseg-edge recording "
                                 f"(no {schemas.MISSION_METADATA} metadata)")
        self.node: str = mission["node"]
        self.swarm: str = mission["swarm"]
        self.mission: dict = json.loads(mission["mission"])

    def wire_messages(self, direction: str | None = None) -> Iterator[WireMessage]:
        """The wire messages in log-time order, of one direction (`sent`, `received`) or both."""
        for schema, channel, message in self._reader.iter_messages(log_time_order=True):
            if channel.message_encoding != schemas.WIRE_ENCODING:
                continue
            meta = channel.metadata
            if direction is not None and meta["direction"] != direction:
                continue
            yield WireMessage(meta["key"], meta["direction"], meta["msg_type"], meta["sender"], meta["receiver"],
                              bytes(message.data), message.log_time, message.publish_time)

    def viewer_messages(self, topic: str) -> Iterator[bytes]:
        """The JSON messages of viewer channel `topic` (`schemas.VIEWER_SCHEMAS`) in log-time order."""
        for _schema, channel, message in self._reader.iter_messages(topics=[topic], log_time_order=True):
            yield bytes(message.data)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
