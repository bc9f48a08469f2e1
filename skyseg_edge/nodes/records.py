"""Frame records and the mission summary.

The leader writes one JSON record per frame to `frames.jsonl` as the frame completes, and at the
end a `summary.json` built from the records and the byte counters of every node:

- `frames`, `frames_complete`, `frames_degraded`, `followers`;
- `bytes`: per message type (`patch_request`, `result`, `bnstats`, `bnaggregate`, `bncall`)
  `messages`, `data_bytes`, `payload_bytes`: requests, BN aggregates and calls for BN statistics
  (the star topology's) as the leader sent them, results as the leader received them (late ones included), BN stats as the followers
  sent them (from their own reports);
- `bytes_per_follower_per_frame`: `result` (data bytes of one refinement: the result data bytes
  received over the result messages received, late ones in both), `bnstats` (data bytes one
  follower sends of its BN statistics in one frame: to its peers, or to the leader in the star)
  and `bnaggregate` (data bytes of the leader's aggregates one follower receives in one frame);
- `leader_bytes`: the leader's counters per direction (`sent`, `received`), `by_type` and
  `by_link`; the frame records' `leader_bytes` (what each frame added) sum to it;
- `follower_bytes`: the same for every follower's counters added up (BN statistics both ways,
  results sent, requests received), from the reports the leader asks the followers for at the
  end of the mission; the leader then rewrites each frame record with its `follower_bytes` (the
  followers' messages carrying that frame's id), and these sum to it (a message of a frame the
  leader never flew is only in the total);
- `follower_reports` / `followers_unreported`: the members whose reports are in, and those that
  never answered (their counters are missing from the figures);
- `latency_ms`: per stage and `e2e`, `p50` / `p95` on the wall clock and `device_p50` /
  `device_p95` on the device clock;
- `throughput`: `frames`, `device_span_ms` / `wall_span_ms` (from the first frame's capture to
  the last frame's fusion, on each clock) and `device_fps` / `wall_fps` (frames over the span:
  every frame is captured and fused inside it), for pipelined and unpipelined missions alike;
- `overruns`: frames where the host took longer than the device would have, overruns per stage,
  and how far the wall clock fell behind the device clock (`overrun_statistics`);
- `malformed` ({key kind: n}) and `rejected` ({key kind: {reason: n}}): every node's rejected
  messages, added up (reasons in `nodes/admission.py` and `transport/counters.py`);
- `fused_shape`, and `miou` (percent, over the confusion of all frames) when there is ground truth.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from skyseg_edge.atomic import write_text_atomic
from skyseg_edge.metrics import iou_per_class, mean_iou

MESSAGE_TYPES = ("patch_request", "result", "bnstats", "bnaggregate", "bncall")
#: The frame records' file in a mission's output folder.
FRAME_LOG = "frames.jsonl"


def percentiles(values: Iterable[float]) -> dict[str, float]:
    values = [v for v in values if v is not None]
    if not values:
        return {"p50": float("nan"), "p95": float("nan")}
    return {"p50": round(float(np.percentile(values, 50)), 3), "p95": round(float(np.percentile(values, 95)), 3)}


def stage_statistics(records: list[dict]) -> dict[str, dict[str, float]]:
    """p50 / p95 of every stage (per-follower stages pooled by their prefix) on both clocks."""
    wall: dict[str, list[float]] = defaultdict(list)
    device: dict[str, list[float]] = defaultdict(list)
    for record in records:
        for name, times in record["stages"].items():
            stage = name.split("/")[0]
            wall[stage].append(times["wall_ms"])
            device[stage].append(times["device_ms"])
    statistics = {}
    for stage in wall:
        w, d = percentiles(wall[stage]), percentiles(device[stage])
        statistics[stage] = {"p50": w["p50"], "p95": w["p95"], "device_p50": d["p50"], "device_p95": d["p95"]}
    return statistics


def throughput(frames: int, *, device_span_ms: float, wall_span_ms: float) -> dict[str, float | int]:
    """A mission's frames per second on both clocks: {frames, device_fps, wall_fps,
    device_span_ms, wall_span_ms}. Each span runs from the first frame's capture to the last
    frame's fusion, so every one of the `frames` lies inside it: fps = frames / span (not
    frames - 1, which counts the frame intervals of a steady stream; not the sum of the frames'
    e2e times, which counts the overlap of pipelined frames twice). An empty span gives 0 fps."""

    def fps(span_ms: float) -> float:
        return round(frames / (span_ms / 1000.0), 4) if frames and span_ms > 0 else 0.0

    return {"frames": frames, "device_fps": fps(device_span_ms), "wall_fps": fps(wall_span_ms),
            "device_span_ms": round(device_span_ms, 3), "wall_span_ms": round(wall_span_ms, 3)}


def overrun_statistics(records: list[dict]) -> dict:
    """How far the host fell behind the emulated devices: `frames` with any overrun, the count of
    overruns per stage (per-follower stages pooled by their prefix), and `wall_behind_device_ms`,
    the frames' end-to-end wall time minus their device time, summed (under `--pace realtime`,
    how far the wall clock ends up behind the device clock; 0 when the host kept up)."""
    per_stage: dict[str, int] = defaultdict(int)
    for record in records:
        for name in record["overrun_stages"]:
            per_stage[name.split("/")[0]] += 1
    behind_ms = sum(r["stages"]["e2e"]["wall_ms"] - r["stages"]["e2e"]["device_ms"] for r in records if "e2e" in r["stages"])
    return {
        "frames": sum(1 for r in records if r["overrun_stages"]),
        "per_stage": dict(sorted(per_stage.items())),
        "wall_behind_device_ms": round(max(0.0, behind_ms), 3),
    }


def merge_bytes(reports: Iterable[Mapping], direction: str) -> dict[str, dict[str, int]]:
    """Sum the `<direction>.by_type` tallies (direction `sent` or `received`) of several nodes'
    counter snapshots."""
    total = {kind: {"messages": 0, "data_bytes": 0, "payload_bytes": 0} for kind in MESSAGE_TYPES}
    for report in reports:
        for kind, tally in report.get(direction, {}).get("by_type", {}).items():
            if kind in total:
                for field in total[kind]:
                    total[kind][field] += int(tally[field])
    return total


def merge_rejections(reports: Iterable[Mapping]) -> dict[str, dict[str, int]]:
    """Sum the `rejected` counts ({key kind: {reason: n}}) of several nodes' counter snapshots."""
    total: dict[str, dict[str, int]] = {}
    for report in reports:
        for kind, reasons in report.get("rejected", {}).items():
            for reason, count in reasons.items():
                total.setdefault(kind, {})[reason] = total.get(kind, {}).get(reason, 0) + int(count)
    return {kind: dict(sorted(reasons.items())) for kind, reasons in sorted(total.items())}


def merge_zenoh_refusals(reports: Iterable[Mapping]) -> dict | None:
    """Sum what Zenoh refused before the nodes saw it (`zenoh_refused` of secure nodes' counter
    snapshots, `transport.zenoh_log`); None when no node counted (an insecure mission)."""
    counted = [report["zenoh_refused"] for report in reports if "zenoh_refused" in report]
    if not counted:
        return None
    total: dict = {"denied": {}, "denied_by": {}, "handshakes": 0}
    for refused in counted:
        for view in ("denied", "denied_by"):
            for name, count in refused.get(view, {}).items():
                total[view][name] = total[view].get(name, 0) + int(count)
        total["handshakes"] += int(refused.get("handshakes", 0))
    return {"denied": dict(sorted(total["denied"].items())), "denied_by": dict(sorted(total["denied_by"].items())),
            "handshakes": total["handshakes"]}


def counter_totals(snapshot: Mapping) -> dict[str, dict[str, dict[str, dict[str, int]]]]:
    """The `by_type` and `by_link` tallies of both directions of a node's counter snapshot."""
    return {
        direction: {
            view: {name: dict(tally) for name, tally in snapshot.get(direction, {}).get(view, {}).items()}
            for view in ("by_type", "by_link")
        }
        for direction in ("sent", "received")
    }


def _add_tallies(into: dict, tallies: Mapping) -> None:
    for name, tally in tallies.items():
        total = into.setdefault(name, {"messages": 0, "data_bytes": 0, "payload_bytes": 0})
        for field in total:
            total[field] += int(tally[field])


def follower_totals(reports: Iterable[Mapping]) -> dict[str, dict[str, dict[str, dict[str, int]]]]:
    """The followers' `counter_totals`, added up: every byte they sent and received, by type
    and by link."""
    totals: dict = {direction: {"by_type": {}, "by_link": {}} for direction in ("sent", "received")}
    for report in reports:
        for direction, views in counter_totals(report).items():
            for view, tallies in views.items():
                _add_tallies(totals[direction][view], tallies)
    return totals


def follower_frame_bytes(reports: Iterable[Mapping], frame_id: int) -> dict[str, dict[str, dict[str, dict[str, int]]]]:
    """What the followers sent and received of messages carrying frame `frame_id`, by type and
    by link (their counters' `by_frame` and `by_frame_link`), added up over the followers."""
    frame = str(frame_id)
    totals: dict = {direction: {"by_type": {}, "by_link": {}} for direction in ("sent", "received")}
    for report in reports:
        for direction in ("sent", "received"):
            counted = report.get(direction, {})
            _add_tallies(totals[direction]["by_type"], counted.get("by_frame", {}).get(frame, {}))
            _add_tallies(totals[direction]["by_link"], counted.get("by_frame_link", {}).get(frame, {}))
    return totals


def with_follower_bytes(records: list[dict], reports: Iterable[Mapping]) -> list[dict]:
    """The frame records, each with `follower_bytes` (`follower_frame_bytes` of its frame)."""
    reports = list(reports)
    return [{**record, "follower_bytes": follower_frame_bytes(reports, record["frame"])} for record in records]


def counter_delta(now: Mapping, before: Mapping | None) -> dict[str, dict[str, dict[str, dict[str, int]]]]:
    """What the `counter_totals` `now` added to `before` (None: nothing counted before); tallies
    that did not change are left out."""
    delta: dict = {}
    for direction, views in now.items():
        delta[direction] = {}
        for view, tallies in views.items():
            changed = {}
            for name, tally in tallies.items():
                old = (before or {}).get(direction, {}).get(view, {}).get(name, {})
                diff = {field: value - old.get(field, 0) for field, value in tally.items()}
                if any(diff.values()):
                    changed[name] = diff
            delta[direction][view] = changed
    return delta


def summarise(records: list[dict], *, followers: int, leader_counters: Mapping,
              follower_counters: Iterable[Mapping] = (), confusion: np.ndarray | None,
              class_names: tuple[str, ...], fused_hw: tuple[int, int], throughput: Mapping | None = None,
              extra: Mapping | None = None) -> dict:
    """The mission's summary.json (module docstring); `throughput` is the leader's
    (`throughput()`), left out if None."""
    follower_counters = list(follower_counters)
    sent = {
        "patch_request": merge_bytes([leader_counters], "sent")["patch_request"],
        "result": merge_bytes([leader_counters], "received")["result"],
        "bnstats": merge_bytes(follower_counters, "sent")["bnstats"],
        "bnaggregate": merge_bytes([leader_counters], "sent")["bnaggregate"],
        "bncall": merge_bytes([leader_counters], "sent")["bncall"],
    }
    participations = sum(len(r["cells"]) for r in records)
    summary = {
        "frames": len(records),
        "frames_complete": sum(1 for r in records if not r["degraded"]),
        "frames_degraded": sum(1 for r in records if r["degraded"]),
        "followers": followers,
        "bytes": sent,
        "leader_bytes": counter_totals(leader_counters),
        "follower_bytes": follower_totals(follower_counters),
        "bytes_per_follower_per_frame": {
            "result": sent["result"]["data_bytes"] // sent["result"]["messages"] if sent["result"]["messages"] else 0,
            "bnstats": sent["bnstats"]["data_bytes"] // participations if participations else 0,
            "bnaggregate": sent["bnaggregate"]["data_bytes"] // participations if participations else 0,
        },
        "latency_ms": stage_statistics(records),
        **({"throughput": dict(throughput)} if throughput is not None else {}),
        "overruns": overrun_statistics(records),
        "fused_shape": list(fused_hw),
        "late_results": sum(r["late_results"] for r in records),
        "malformed": dict(leader_counters.get("malformed", {})),
    }
    for counters in follower_counters:
        for kind, count in counters.get("malformed", {}).items():
            summary["malformed"][kind] = summary["malformed"].get(kind, 0) + count
    summary["rejected"] = merge_rejections([leader_counters, *follower_counters])
    refused_by_zenoh = merge_zenoh_refusals([leader_counters, *follower_counters])
    if refused_by_zenoh is not None:
        summary["zenoh_refused"] = refused_by_zenoh
    if confusion is not None and confusion.sum() > 0:
        summary["miou"] = round(100 * mean_iou(confusion), 2)
        summary["iou_per_class"] = {
            name: (None if np.isnan(iou) else round(100 * float(iou), 2))
            for name, iou in zip(class_names, iou_per_class(confusion))
        }
    if extra:
        summary.update(extra)
    return summary


def write_frame_log(path: Path, records: list[dict]) -> None:
    """`frames.jsonl` rewritten whole with `records` (under a temporary name, then renamed): the
    leader's, once the followers' reports have added each record's `follower_bytes`."""
    write_text_atomic(path, "".join(json.dumps(record) + "\n" for record in records))


class FrameLog:
    """Appends frame records to `frames.jsonl` (if `out_dir`) and keeps them for the summary.

    The file is an append-only log that others read while it grows: each record is one line,
    written with a single `os.write` of the whole line (JSON, then a newline) on a file opened
    with O_APPEND, so a reader never sees half of a line in the middle of the file. Only a crash
    in the middle of a write can leave an unfinished last line (one without its newline);
    `read_frame_records` skips it and `trim_frame_log` removes it.
    """

    def __init__(self, out_dir: Path | None):
        self.records: list[dict] = []
        self._fd: int | None = None
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(out_dir / FRAME_LOG, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)

    def add(self, record: dict) -> None:
        self.records.append(record)
        if self._fd is not None:
            line = memoryview((json.dumps(record) + "\n").encode("utf-8"))
            while line:  # a regular file takes the whole line at once; loop in case it does not
                line = line[os.write(self._fd, line):]

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class FrameLogTail:
    """Reads a `frames.jsonl` that may still be growing, each record once: `read_new()` returns
    the records of the whole lines (ending with a newline) added since its last call. An
    unfinished last line is a record being written and waits for the next call; a whole line
    that is not JSON raises ValueError (the log is append-only with whole lines, so that is a
    damaged file, not a write in progress). A log replaced under the reader (the leader rewrites
    it with the followers' bytes at the end: another inode) or cut shorter is read again from
    its start, and only its records past those already returned come back."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._lines = 0
        self._inode: int | None = None

    def read_new(self) -> list[dict]:
        try:
            with open(self.path, "rb") as file:
                status = os.fstat(file.fileno())
                already = 0
                if status.st_ino != self._inode or status.st_size < self._offset:
                    already, self._offset, self._lines, self._inode = self._lines, 0, 0, status.st_ino
                file.seek(self._offset)
                data = file.read()
        except FileNotFoundError:
            return []
        whole, newline, _unfinished = data.rpartition(b"\n")
        if not newline:
            return []
        records = []
        for number, line in enumerate(whole.split(b"\n"), start=self._lines + 1):
            try:
                records.append(json.loads(line))
            except ValueError:
                raise ValueError(f"{self.path}: line {number} is not a JSON record") from None
        self._lines += len(records)
        self._offset += len(whole) + 1
        return records[already:]


def read_frame_records(path: Path) -> list[dict]:
    """The records of a `frames.jsonl` that may still be growing (none if it does not exist):
    its whole lines, as `FrameLogTail` reads them."""
    return FrameLogTail(path).read_new()


def trim_frame_log(path: Path) -> bool:
    """Cut an unfinished last line (a writer that died mid-write) off `frames.jsonl`, so that
    the file holds whole lines only; whether there was one. Call it once no process writes."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return False
    if not data or data.endswith(b"\n"):
        return False
    with open(path, "r+b") as file:
        file.truncate(data.rfind(b"\n") + 1)
    return True
