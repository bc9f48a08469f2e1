"""Scaling with the number of followers: bytes per follower and frame latency, 1 to 8 followers.

One mission per follower count (grid 2x2 up to four followers, 3x3 beyond), link profile
(`ideal` and one shared WiFi channel for the whole swarm, `wifi-a2a,shared=swarm`: 24 Mbit/s,
one message on the air at a time) and BN topology (`--bn-topology`). All-to-all, the paper's:
every follower sends its BN statistics to every other one, so the BN-stat bytes per follower
grow as 71,488 x (N - 1) and the swarm's as N x (N - 1). Star: each follower sends its statistics
once, to the leader, and receives one aggregate, 71,488 B each way whatever N; the swarm's BN
bytes are 2 N x 71,488 (`adapt/star.py`).

Latency: the wall clock (this machine: N + 1 processes on its cores) and the device clock of
the live swarm; and `model e2e`, `emulation.predict_frame` with the mission's message sizes,
with and without the BN exchange (all-to-all only: the model schedules no aggregates). In the live swarm each process schedules only the messages it
sends or receives, so on a swarm-wide channel it misses one follower's BN stats delaying another
follower's result; the model schedules every message on the one channel (docs/emulation.md).
"""

from __future__ import annotations

from pathlib import Path

from bench import missions, plots
from bench.harness import Options, markdown_table
from skyseg_edge.config import ALL_TO_ALL, BN_TOPOLOGIES
from skyseg_edge.nodes.records import stage_statistics

NAME = "scaling"
TITLE = "Scaling with the number of followers"

FRAMES, QUICK_FRAMES = 5, 2
WARMUP_FRAMES = 1
FOLLOWERS, QUICK_FOLLOWERS = tuple(range(1, 9)), (1, 3, 5)
LINKS = ("ideal", "wifi-a2a,shared=swarm")


def figures(flown: missions.Flown) -> dict:
    summary, mission = flown.summary, flown.mission
    per_follower = summary["bytes_per_follower_per_frame"]
    payload = {kind: tally["payload_bytes"] for kind, tally in summary["bytes"].items()}
    e2e = stage_statistics(flown.measured_records)["e2e"]
    modelled = mission.option("bn_topology") == ALL_TO_ALL
    return {
        "mission": mission.to_json(),
        "command": flown.command,
        "run_dir": str(flown.out_dir),
        "result_data_bytes_per_follower": per_follower["result"],
        "bnstats_data_bytes_per_follower": per_follower["bnstats"],
        "bnaggregate_data_bytes_per_follower": per_follower["bnaggregate"],
        "payload_bytes_per_frame": sum(payload.values()) // mission.frames,
        "bn_payload_bytes_per_frame": (payload["bnstats"] + payload["bnaggregate"]) // mission.frames,
        "e2e_ms": e2e,
        "model_e2e_ms": missions.predicted_e2e_ms(flown) if modelled else None,
        "model_e2e_without_bnstats_ms": missions.predicted_e2e_ms(flown, bnstats=False) if modelled else None,
    }


def measure(options: Options) -> dict:
    frames = options.pick("frames", FRAMES, QUICK_FRAMES)
    warmup = options.pick("warmup_frames", WARMUP_FRAMES, WARMUP_FRAMES)
    runs = []
    for link in options.pick("links", LINKS, LINKS):
        for topology in BN_TOPOLOGIES:
            for followers in options.pick("followers", FOLLOWERS, QUICK_FOLLOWERS):
                mission = missions.Mission(followers, frames + warmup, warmup, link=link, bn_topology=topology)
                runs.append(figures(missions.fly(mission, options, NAME)))
    return {"frames": frames, "warmup_frames": warmup, "runs": runs}


def _by_link(result: dict, topology: str = ALL_TO_ALL) -> dict[str, list[dict]]:
    """The runs of one BN topology by link (runs of a result without topologies are all-to-all)."""
    links: dict[str, list[dict]] = {}
    for run in result["runs"]:
        if run["mission"].get("bn_topology", ALL_TO_ALL) == topology:
            links.setdefault(run["mission"]["link"], []).append(run)
    return links


def _ms(value: float | None, sign: str = "") -> str:
    return "-" if value is None else f"{value:{sign}.0f}"


def markdown(result: dict) -> str:
    byte_rows, latency_rows = [], []
    for topology in BN_TOPOLOGIES:
        links = _by_link(result, topology)
        if not links:
            continue
        byte_rows += [[topology, run["mission"]["followers"], "x".join(map(str, run["mission"]["grid"])),
                       f"{run['result_data_bytes_per_follower']:,}", f"{run['bnstats_data_bytes_per_follower']:,}",
                       f"{run.get('bnaggregate_data_bytes_per_follower', 0):,}",
                       f"{run.get('bn_payload_bytes_per_frame', run.get('bnstats_payload_bytes_per_frame')):,}",
                       f"{run['payload_bytes_per_frame']:,}"]
                      for run in next(iter(links.values()))]
        for link, runs in links.items():
            for run in runs:
                e2e, model, without = run["e2e_ms"], run["model_e2e_ms"], run["model_e2e_without_bnstats_ms"]
                latency_rows.append([link, topology, run["mission"]["followers"], f"{e2e['p50']:.0f}",
                                     f"{e2e['device_p50']:.0f}", f"{e2e['device_p95']:.0f}", _ms(model), _ms(without),
                                     "-" if model is None else f"{model - without:+.0f}"])
    return "\n\n".join([
        f"{result['frames']} frames per mission after {result['warmup_frames']} warm-up frame(s), device tx2-maxn.",
        "Bytes (the same on every link):\n\n" + markdown_table(
            ["BN topology", "followers", "grid", "result data B / follower / frame",
             "BN-stat data B sent / follower / frame", "BN aggregate data B received / follower / frame",
             "BN payload B / frame (swarm)", "payload B / frame (swarm)"], byte_rows, right=set(range(1, 8))),
        "Frame latency (ms):\n\n" + markdown_table(
            ["link", "BN topology", "followers", "wall p50", "device p50", "device p95", "model e2e",
             "model without BN stats", "BN exchange"], latency_rows, right=set(range(2, 9))),
    ])


def draw(result: dict, prefix: Path) -> list[Path]:
    links = _by_link(result)
    first = next(iter(links.values()))
    counts = [run["mission"]["followers"] for run in first]
    ticks = [float(n) for n in range(min(counts), max(counts) + 1)]
    bytes_series = {
        "result data per follower": (counts, [run["result_data_bytes_per_follower"] for run in first]),
        "BN-stat data per follower (all-to-all)": (counts, [run["bnstats_data_bytes_per_follower"] for run in first]),
    }
    star = next(iter(_by_link(result, "star").values()), [])
    if star:
        bytes_series["BN-stat data per follower (star)"] = (
            [run["mission"]["followers"] for run in star], [run["bnstats_data_bytes_per_follower"] for run in star])
    latency_series = {}
    for link, runs in links.items():
        xs = [run["mission"]["followers"] for run in runs]
        latency_series[f"{link}: device p50, live swarm"] = (xs, [run["e2e_ms"]["device_p50"] for run in runs])
        if link != "ideal":
            latency_series[f"{link}: model, one schedule"] = (xs, [run["model_e2e_ms"] for run in runs])
    latency_series[f"{next(iter(links))}: wall p50 (this machine)"] = (counts, [run["e2e_ms"]["p50"] for run in first])
    return [
        plots.line_chart(prefix.with_name(f"{prefix.name}-bytes.png"), "bytes per follower per frame", "followers",
                         "data bytes", bytes_series, x_ticks=ticks),
        plots.line_chart(prefix.with_name(f"{prefix.name}-latency.png"), "frame latency against followers",
                         "followers", "ms", latency_series, x_ticks=ticks),
    ]
