"""Transmission volume: bytes per message type, per link, per follower and per frame.

L-F, L-2F and L-3F at 600x400 (SDD setting) and at 400x300 (FloodNet setting, `--camera
floodnet`), each a real swarm mission. The data columns of the paper's framework table are
asserted exactly (the suite fails if any differs), and so are the message counts and that every
frame sends the same bytes. The header overhead is (payload - data) / data of each message type.

Beside each paper setting (under --quick: L-3F 600x400 only) the same mission flies with
`--preset fast` (compact results, docs/wire-format.md; the star BN topology, docs/algorithms.md;
the leader's pipelining): its result bytes per follower per frame are a column of the same
table, checked against `COMPACT_TARGET_RESULT_BYTES` at 600x400, and its BN bytes (71,488 out and
71,488 in per follower and frame, whatever the swarm's size) and message counts are exact. Then
`codec_timing` encodes and decodes real follower results (the follower checkpoint on the first
scenes' cells, in this process) in both wires.
"""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from pathlib import Path

from bench import missions, plots
from bench.harness import FigureMismatch, Options, markdown_table
from skyseg_edge.presets import FAST
from skyseg_edge.protocol import (
    MESSAGE_TYPES,
    PAPER_BNSTATS_BYTES,
    RESULT_BYTES_PER_PIXEL,
    WIRES,
    RefinementResult,
    decode,
    encode,
)

NAME = "volume"
TITLE = "Transmission volume"

FRAMES, QUICK_FRAMES = 5, 2
FOLLOWERS = (1, 2, 3)
CAMERAS = ("sdd", "floodnet")
#: Settings also flown with `--preset fast`: every one, and under --quick L-3F 600x400 only.
QUICK_FAST_SETTINGS = (("sdd", 3),)
#: The compact wire's target, result data bytes per follower per frame at 600x400 (issue 16).
COMPACT_TARGET_RESULT_BYTES = 100_000
#: Real follower results `codec_timing` encodes and decodes (under --quick one), and how often each.
TIMED_RESULTS, QUICK_TIMED_RESULTS, TIMED_REPEATS = 3, 1, 20
#: The paper's framework table, data bytes per follower per frame: (fusion data, BN-stat data).
PAPER_BYTES_PER_FOLLOWER = {
    ("sdd", 1): (1_440_000, 0), ("sdd", 2): (1_440_000, 71_488), ("sdd", 3): (1_440_000, 142_976),
    ("floodnet", 1): (720_000, 0), ("floodnet", 2): (720_000, 71_488), ("floodnet", 3): (720_000, 142_976),
}


def expected_bytes_per_follower(camera: str, followers: int) -> tuple[tuple[int, int], str]:
    """(fusion data, BN-stat data) per follower per frame and where the figure comes from."""
    if (camera, followers) in PAPER_BYTES_PER_FOLLOWER:
        return PAPER_BYTES_PER_FOLLOWER[camera, followers], "paper"
    height, width = missions.CAMERAS[camera]
    return (height * width * RESULT_BYTES_PER_PIXEL, PAPER_BNSTATS_BYTES * (followers - 1)), "formula"


def _sent_by(flown: missions.Flown, view: str) -> dict:
    """Every node's `sent.<view>` tallies, summed (view `by_link` or `by_frame`)."""
    total: dict = defaultdict(lambda: defaultdict(int))
    for report in flown.reports.values():
        for key, value in report["sent"][view].items():
            tallies = value.values() if view == "by_frame" else [value]
            for tally in tallies:
                for field in ("messages", "data_bytes", "payload_bytes"):
                    total[key][field] += tally[field]
    return {key: dict(value) for key, value in sorted(total.items())}


def figures(flown: missions.Flown) -> dict:
    """The byte figures of one mission."""
    mission, summary = flown.mission, flown.summary
    frames, followers = mission.frames, mission.followers
    by_type = {}
    for kind in MESSAGE_TYPES:
        tally = summary["bytes"][kind]
        overhead = tally["payload_bytes"] - tally["data_bytes"]
        by_type[kind] = {
            **tally,
            "messages_per_frame": tally["messages"] / frames,
            "data_bytes_per_message": tally["data_bytes"] // max(tally["messages"], 1),
            "payload_bytes_per_message": tally["payload_bytes"] // max(tally["messages"], 1),
            "header_bytes_per_message": overhead // max(tally["messages"], 1),
            "header_overhead_pct": round(100 * overhead / tally["data_bytes"], 4) if tally["data_bytes"] else None,
        }
    per_follower = summary["bytes_per_follower_per_frame"]
    by_link = {link: {**tally, "data_bytes_per_frame": tally["data_bytes"] / frames,
                      "payload_bytes_per_frame": tally["payload_bytes"] / frames}
               for link, tally in _sent_by(flown, "by_link").items()}
    by_frame = _sent_by(flown, "by_frame")
    data_per_frame = sorted({tally["data_bytes"] for tally in by_frame.values()})
    payload_per_frame = sorted({tally["payload_bytes"] for tally in by_frame.values()})
    return {
        "mission": mission.to_json(),
        "command": flown.command,
        "run_dir": str(flown.out_dir),
        "by_type": by_type,
        "per_follower_per_frame": {
            "result_data_bytes": per_follower["result"],
            "bnstats_data_bytes": per_follower["bnstats"],
            "bnaggregate_data_bytes": per_follower["bnaggregate"],
            "result_payload_bytes": by_type["result"]["payload_bytes_per_message"],
            "bnstats_payload_bytes": by_type["bnstats"]["payload_bytes_per_message"] * (followers - 1),
        },
        "by_link": by_link,
        "per_frame": {"data_bytes": data_per_frame, "payload_bytes": payload_per_frame},
    }


def checks(camera: str, followers: int, frames: int, measured: dict) -> list[dict]:
    """The exact figures this mission must show."""
    (result_bytes, bnstats_bytes), source = expected_bytes_per_follower(camera, followers)
    per_follower, by_type = measured["per_follower_per_frame"], measured["by_type"]
    rows = [
        ("fusion data bytes per follower per frame", source, result_bytes, per_follower["result_data_bytes"]),
        ("BN-stat data bytes per follower per frame", source, bnstats_bytes, per_follower["bnstats_data_bytes"]),
        ("results sent", "mission", followers * frames, by_type["result"]["messages"]),
        ("BN-stat messages sent", "mission", followers * (followers - 1) * frames, by_type["bnstats"]["messages"]),
        ("patch requests sent", "mission", followers * frames, by_type["patch_request"]["messages"]),
        ("distinct data-byte totals over frames", "mission", 1, len(measured["per_frame"]["data_bytes"])),
    ]
    return [{"setting": f"{missions.mission_name(followers)} {camera}", "figure": figure, "source": source_name,
             "expected": expected, "measured": value, "ok": expected == value}
            for figure, source_name, expected, value in rows]


def fast_checks(camera: str, followers: int, frames: int, measured: dict) -> list[dict]:
    """What a `--preset fast` mission must show: the star's BN bytes (one payload out and one in
    per follower and frame, none alone) and message counts, and at 600x400 result bytes within
    the target."""
    sharing = followers >= 2
    per_follower, by_type = measured["per_follower_per_frame"], measured["by_type"]
    bn_bytes = PAPER_BNSTATS_BYTES if sharing else 0
    bn_messages = followers * frames if sharing else 0
    rows = [
        ("star BN-stat data bytes sent per follower per frame", "star", bn_bytes, per_follower["bnstats_data_bytes"]),
        ("star BN aggregate data bytes received per follower per frame", "star", bn_bytes,
         per_follower["bnaggregate_data_bytes"]),
        ("results sent", "mission", followers * frames, by_type["result"]["messages"]),
        ("BN-stat messages sent", "mission", bn_messages, by_type["bnstats"]["messages"]),
        ("BN aggregates sent", "mission", bn_messages, by_type["bnaggregate"]["messages"]),
        ("calls for BN statistics sent", "mission", bn_messages, by_type["bncall"]["messages"]),
    ]
    rows = [(figure, source, expected, value, expected == value) for figure, source, expected, value in rows]
    if camera == "sdd":
        value = per_follower["result_data_bytes"]
        rows.append(("compact fusion data bytes per follower per frame (at most)", "target",
                     COMPACT_TARGET_RESULT_BYTES, value, value <= COMPACT_TARGET_RESULT_BYTES))
    return [{"setting": f"{missions.mission_name(followers)} {camera} fast", "figure": figure, "source": source,
             "expected": expected, "measured": value, "ok": ok}
            for figure, source, expected, value, ok in rows]


def codec_timing(options: Options) -> dict:
    """Encode + decode time and bytes of real follower results (600x400) in each wire: the
    follower checkpoint on the first cells of the first scene (`TIMED_RESULTS`), in this process."""
    _, follower_weights = missions.weights(options)
    results, num_classes = missions.follower_results(
        follower_weights, QUICK_TIMED_RESULTS if options.quick else TIMED_RESULTS,
        scene_cache=str(options.runs_dir / "scenes"))
    timing = {}
    for wire in WIRES:
        encode_ms, decode_ms, data_bytes = [], [], []
        for result in results:
            for _ in range(TIMED_REPEATS):
                start = time.perf_counter()
                payload = encode(result, swarm="skyseg", sender="follower-1", wire=wire)
                encoded = time.perf_counter()
                envelope = decode(payload, expected_type=RefinementResult, num_classes=num_classes, wire=wire)
                decoded = time.perf_counter()
                encode_ms.append((encoded - start) * 1e3)
                decode_ms.append((decoded - encoded) * 1e3)
            data_bytes.append(envelope.data_bytes)
        timing[wire] = {"encode_ms_p50": statistics.median(encode_ms), "decode_ms_p50": statistics.median(decode_ms),
                        "data_bytes": data_bytes, "hw": list(results[0].hw)}
    return {"results": len(results), "repeats": TIMED_REPEATS, "by_wire": timing}


def measure(options: Options) -> dict:
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    followers = options.pick("followers", FOLLOWERS, FOLLOWERS)
    settings, all_checks = [], []
    for camera in CAMERAS:
        for count in followers:
            mission = missions.Mission(count, frames, camera=camera)
            measured = figures(missions.fly(mission, options, NAME))
            measured["checks"] = checks(camera, count, frames, measured)
            if not options.quick or (camera, count) in QUICK_FAST_SETTINGS:
                fast = figures(missions.fly(missions.Mission(count, frames, camera=camera, preset=FAST), options, NAME))
                fast["checks"] = fast_checks(camera, count, frames, fast)
                measured["fast"] = fast
                measured["checks"] += fast["checks"]
            all_checks += measured["checks"]
            settings.append(measured)
    result = {"frames": frames, "settings": settings, "codec": codec_timing(options),
              "all_checks_ok": all(check["ok"] for check in all_checks)}
    failed = [check for check in all_checks if not check["ok"]]
    if failed:
        listing = "; ".join(f"{c['setting']}: {c['figure']} {c['measured']:,} != {c['expected']:,}" for c in failed)
        raise FigureMismatch(f"byte figures differ from the expected ones: {listing}", result)
    return result


def _setting(measured: dict) -> str:
    mission = measured["mission"]
    height, width = mission["capture_hw"]
    return f"{mission['name']} {width}x{height}"


def markdown(result: dict) -> str:
    paper_rows, type_rows, frame_rows = [], [], []
    for measured in result["settings"]:
        setting, per, by_type = _setting(measured), measured["per_follower_per_frame"], measured["by_type"]
        expected = {c["figure"]: c for c in measured["checks"]}
        fusion = expected["fusion data bytes per follower per frame"]
        bnstats = expected["BN-stat data bytes per follower per frame"]
        fast = measured.get("fast")
        fast_per = fast["per_follower_per_frame"] if fast else None
        paper_rows.append([setting, f"{per['result_data_bytes']:,}",
                           f"{fast_per['result_data_bytes']:,.0f}" if fast else "-",
                           f"{per['bnstats_data_bytes']:,}",
                           f"{fast_per['bnstats_data_bytes']:,} / {fast_per['bnaggregate_data_bytes']:,}" if fast else "-",
                           f"{fusion['expected']:,} / {bnstats['expected']:,} ({fusion['source']})",
                           "yes" if all(check["ok"] for check in measured["checks"]) else "**NO**",
                           f"{per['result_payload_bytes']:,}", f"{per['bnstats_payload_bytes']:,}"])
        for kind in MESSAGE_TYPES:
            tally = by_type[kind]
            if not tally["messages"]:
                continue
            overhead = tally["header_overhead_pct"]
            type_rows.append([setting, kind, f"{tally['messages_per_frame']:g}", f"{tally['data_bytes_per_message']:,}",
                              f"{tally['payload_bytes_per_message']:,}", f"{tally['header_bytes_per_message']:,}",
                              "-" if overhead is None else f"{overhead:.3f}%"])
        data, payload = measured["per_frame"]["data_bytes"], measured["per_frame"]["payload_bytes"]
        frame_rows.append([setting, " / ".join(f"{v:,}" for v in data), " / ".join(f"{v:,}" for v in payload)])
    l3f = next((m for m in result["settings"] if m["mission"]["followers"] == 3 and m["mission"]["camera"] == "sdd"),
               result["settings"][-1])
    link_rows = [[link, f"{t['messages'] / result['frames']:g}", f"{t['data_bytes_per_frame']:,.0f}",
                  f"{t['payload_bytes_per_frame']:,.0f}"] for link, t in l3f["by_link"].items()]
    checked = sum(len(m["checks"]) for m in result["settings"])
    return "\n\n".join([
        f"{result['frames']} frames per mission; data bytes are the arrays, payload bytes the whole Zenoh "
        f"payload (header included). {checked} exact checks: {'all passed' if result['all_checks_ok'] else 'FAILED'}.",
        markdown_table(["setting", "fusion data B / follower / frame", "--preset fast: fusion data B",
                        "BN-stat data B / follower / frame", "--preset fast: BN data B out / in",
                        "expected (paper)", "match", "result payload B", "BN-stat payload B"], paper_rows,
                       right={1, 2, 3, 4, 7, 8}),
        _codec_markdown(result["codec"]),
        markdown_table(["setting", "message", "per frame", "data B", "payload B", "header B", "header overhead"],
                       type_rows, right={2, 3, 4, 5, 6}),
        f"Per link, {_setting(l3f)}, per frame:\n\n"
        + markdown_table(["link", "messages", "data B", "payload B"], link_rows),
        markdown_table(["setting", "data B per frame (all links)", "payload B per frame"], frame_rows),
    ])


def _codec_markdown(codec: dict) -> str:
    rows = [[wire, " / ".join(f"{b:,}" for b in timing["data_bytes"]), f"{timing['encode_ms_p50']:.2f}",
             f"{timing['decode_ms_p50']:.2f}", f"{timing['encode_ms_p50'] + timing['decode_ms_p50']:.2f}"]
            for wire, timing in codec["by_wire"].items()]
    height, width = next(iter(codec["by_wire"].values()))["hw"]
    return (f"Encode + decode of {codec['results']} real follower results ({width}x{height}), "
            f"{codec['repeats']} times each, median:\n\n"
            + markdown_table(["wire", "data B per result", "encode ms", "decode ms", "encode + decode ms"], rows,
                             right={1, 2, 3, 4}))


def draw(result: dict, prefix: Path) -> list[Path]:
    settings = result["settings"]
    parts = {kind: [m["by_type"][kind]["payload_bytes"] / result["frames"] / 1e6 for m in settings]
             for kind in ("result", "bnstats", "patch_request")}
    return [plots.stacked_bars(prefix.with_name(prefix.name + "-bytes.png"), "payload bytes per frame, all links",
                               "MB per frame", [_setting(m) for m in settings], parts,
                               total_format="{:.3f}")]
