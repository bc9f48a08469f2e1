"""The mission summary pinned to independent computations: frame counts on missions built to
have complete, degraded and late frames, percentiles against numpy on unequal frame times, bytes
per follower per frame with late and missing results, and the byte accounting of the records."""

from __future__ import annotations

import json

import numpy as np

from skyseg_edge.nodes import records as frame_records

RESULT_BYTES = 1_440_000  # one 600x400 refinement: int16 label + float32 probability per pixel
RESULT_PAYLOAD = RESULT_BYTES + 576
BN_BYTES = 71_488


def tally(messages, data_bytes, payload_bytes=None):
    return {"messages": messages, "data_bytes": data_bytes,
            "payload_bytes": data_bytes if payload_bytes is None else payload_bytes}


def record(frame, arrived, *, degraded=None, late=0, stages=None):
    """A frame record whose cells went to followers 1.. and `arrived` says which came back."""
    cells = [{"follower": i + 1, "row": 0, "col": i, "score": 0.5, "arrived": a} for i, a in enumerate(arrived)]
    return {
        "frame": frame,
        "degraded": (not all(arrived)) if degraded is None else degraded,
        "cells": cells,
        "stages": stages or {"e2e": {"wall_ms": 10.0, "device_ms": 20.0}},
        "overrun_stages": [name for name, times in (stages or {}).items() if times["wall_ms"] > times["device_ms"]],
        "late_results": late,
    }


def leader_counters(*, requests, results, result_bytes=RESULT_BYTES, malformed=None):
    return {
        "sent": {"by_type": {"patch_request": tally(requests, 0, 300 * requests)},
                 "by_link": {"leader->follower-1": tally(requests, 0, 300 * requests)}},
        "received": {"by_type": {"result": tally(results, results * result_bytes, results * RESULT_PAYLOAD)},
                     "by_link": {"follower-1->leader": tally(results, results * result_bytes,
                                                             results * RESULT_PAYLOAD)}},
        "malformed": malformed or {},
    }


def follower_counters(bn_messages, malformed=None):
    return {"sent": {"by_type": {"bnstats": tally(bn_messages, bn_messages * BN_BYTES)}},
            "malformed": malformed or {}}


def summarise(records, counters, followers_counters=(), confusion=None, followers=2, names=("a", "b", "c")):
    return frame_records.summarise(records, followers=followers, leader_counters=counters,
                                   follower_counters=followers_counters, confusion=confusion,
                                   class_names=names, fused_hw=(800, 1200))


def test_result_bytes_per_follower_per_frame_count_late_results_in_both_sums():
    # Two frames of two followers, one result per frame late: the late result of frame 0 came
    # during frame 1, that of frame 1 never came. Three results of 1,440,000 bytes received.
    records = [record(0, [True, False], late=0), record(1, [True, False], late=1)]
    summary = summarise(records, leader_counters(requests=4, results=3))
    assert summary["bytes"]["result"] == tally(3, 3 * RESULT_BYTES, 3 * RESULT_PAYLOAD)
    assert summary["bytes_per_follower_per_frame"]["result"] == 1_440_000
    assert summary["late_results"] == 1


def test_bytes_per_follower_per_frame_with_missing_results_and_no_results():
    records = [record(0, [False, False]), record(1, [True, False])]
    summary = summarise(records, leader_counters(requests=4, results=1, result_bytes=6 * 100 * 50))
    assert summary["bytes_per_follower_per_frame"]["result"] == 30_000
    nothing = summarise(records, leader_counters(requests=4, results=0))
    assert nothing["bytes_per_follower_per_frame"] == {"result": 0, "bnstats": 0, "bnaggregate": 0}


def test_bnstats_per_follower_per_frame_divides_what_followers_sent_by_participations():
    # Three frames of three participants (9 participations); every follower sends its peers
    # its statistics: 2 messages each, 18 in all.
    records = [record(f, [True, True, True]) for f in range(3)]
    reports = [follower_counters(6), follower_counters(6), follower_counters(6)]
    summary = summarise(records, leader_counters(requests=9, results=9), reports, followers=3)
    assert summary["bytes"]["bnstats"] == tally(18, 18 * BN_BYTES)
    assert summary["bytes_per_follower_per_frame"]["bnstats"] == 2 * BN_BYTES
    assert summary["bytes"]["patch_request"] == tally(9, 0, 2700)


def test_frames_complete_degraded_and_late_on_a_mission_that_has_each():
    records = [
        record(0, [True, True]),                       # complete
        record(1, [True, False], late=0),              # a result missing
        record(2, [True], degraded=True),              # a follower missing: one cell only
        record(3, [True, True], late=2),               # complete, two late results of earlier frames
        record(4, [True, True]),                       # complete
    ]
    summary = summarise(records, leader_counters(requests=9, results=8))
    assert summary["frames"] == 5
    assert summary["frames_complete"] == 3
    assert summary["frames_degraded"] == 2
    assert summary["late_results"] == 2
    assert summary["followers"] == 2


def test_percentiles_agree_with_numpy_on_unequal_frame_times():
    wall = [12.0, 15.5, 11.0, 90.0, 14.25, 13.0, 40.0, 16.0, 12.5, 200.0, 13.5]
    device = [100.0 + 7 * i * i for i in range(len(wall))]
    records = [record(i, [True], stages={"e2e": {"wall_ms": w, "device_ms": d}})
               for i, (w, d) in enumerate(zip(wall, device))]
    e2e = summarise(records, leader_counters(requests=11, results=11))["latency_ms"]["e2e"]
    assert e2e["p50"] == round(float(np.percentile(wall, 50)), 3) == 14.25
    assert e2e["p95"] == round(float(np.percentile(wall, 95)), 3)
    assert e2e["p95"] != round(float(np.percentile(wall, 90)), 3)
    assert e2e["p50"] != round(float(np.mean(wall)), 3)
    assert e2e["device_p50"] == round(float(np.percentile(device, 50)), 3)
    assert e2e["device_p95"] == round(float(np.percentile(device, 95)), 3)


def test_per_follower_stages_are_pooled_by_their_prefix_on_both_clocks():
    stages = [
        {"result_transit/follower-1": {"wall_ms": 1.0, "device_ms": 10.0},
         "result_transit/follower-2": {"wall_ms": 3.0, "device_ms": 30.0},
         "fusion": {"wall_ms": 5.0, "device_ms": 6.0}},
        {"result_transit/follower-1": {"wall_ms": 2.0, "device_ms": 20.0},
         "result_transit/follower-2": {"wall_ms": 9.0, "device_ms": 90.0},
         "fusion": {"wall_ms": 7.0, "device_ms": 8.0}},
    ]
    statistics = frame_records.stage_statistics([{"stages": s} for s in stages])
    assert set(statistics) == {"result_transit", "fusion"}
    transit = statistics["result_transit"]
    assert transit["p50"] == float(np.percentile([1, 3, 2, 9], 50)) == 2.5
    assert transit["p95"] == round(float(np.percentile([1, 3, 2, 9], 95)), 3)
    assert transit["device_p50"] == 25.0
    assert transit["device_p95"] == round(float(np.percentile([10, 30, 20, 90], 95)), 3)
    assert statistics["fusion"] == {"p50": 6.0, "p95": 6.9, "device_p50": 7.0, "device_p95": 7.9}


def test_percentiles_skip_missing_values_and_are_nan_without_any():
    assert frame_records.percentiles([None, 4.0, None, 2.0]) == {"p50": 3.0, "p95": 3.9}
    empty = frame_records.percentiles([None])
    assert np.isnan(empty["p50"]) and np.isnan(empty["p95"])
    assert frame_records.percentiles([1.23456789]) == {"p50": 1.235, "p95": 1.235}


def test_miou_is_a_percent_over_the_summed_confusion_with_absent_classes_left_out():
    confusion = np.array([[2, 1, 0], [0, 3, 0], [0, 0, 0]])   # class c absent
    summary = summarise([record(0, [True])], leader_counters(requests=1, results=1), confusion=confusion)
    iou_a, iou_b = 2 / (3 + 2 - 2), 3 / (3 + 4 - 3)
    assert summary["miou"] == round(100 * (iou_a + iou_b) / 2, 2) == 70.83
    assert summary["iou_per_class"] == {"a": 66.67, "b": 75.0, "c": None}
    no_truth = summarise([record(0, [True])], leader_counters(requests=1, results=1),
                         confusion=np.zeros((3, 3), dtype=np.int64))
    assert "miou" not in no_truth and "iou_per_class" not in no_truth
    assert "miou" not in summarise([record(0, [True])], leader_counters(requests=1, results=1))


def test_malformed_counts_of_every_node_are_added():
    counters = leader_counters(requests=1, results=1, malformed={"result": 2})
    reports = [follower_counters(0, {"patch": 1, "bnstats": 3}), follower_counters(0, {"bnstats": 1})]
    summary = summarise([record(0, [True])], counters, reports)
    assert summary["malformed"] == {"result": 2, "patch": 1, "bnstats": 4}
    assert counters["malformed"] == {"result": 2}, "the leader's report is not modified"


def test_summary_fields_and_extra():
    summary = frame_records.summarise([record(0, [True])], followers=3,
                                      leader_counters=leader_counters(requests=1, results=1),
                                      confusion=None, class_names=(), fused_hw=(800, 1200),
                                      extra={"config": {"seed": 1}})
    assert summary["fused_shape"] == [800, 1200] and summary["followers"] == 3
    assert summary["config"] == {"seed": 1}


def test_throughput_is_the_frames_over_the_span_from_the_first_capture_to_the_last_fusion():
    # Four pipelined frames on the device clock: captured every 400 ms from 0, each fused 800 ms
    # after its capture, so the last fusion is at 1200 + 800 = 2000 ms. Their e2e times sum to
    # 3200 ms (they overlap), and there are 3 intervals between 4 frames.
    captures_ms = [0.0, 400.0, 800.0, 1200.0]
    e2e_ms = 800.0
    span_ms = captures_ms[-1] + e2e_ms - captures_ms[0]
    rate = frame_records.throughput(len(captures_ms), device_span_ms=span_ms, wall_span_ms=8_000.0)
    assert rate == {"frames": 4, "device_fps": 2.0, "wall_fps": 0.5, "device_span_ms": 2000.0,
                    "wall_span_ms": 8000.0}
    assert rate["device_fps"] != round(3 / (span_ms / 1000.0), 4), "frames - 1 over the span"
    assert rate["device_fps"] != round(4 / (4 * e2e_ms / 1000.0), 4), "the frames over their summed e2e"


def test_throughput_of_an_unequal_span_and_of_nothing_flown():
    rate = frame_records.throughput(3, device_span_ms=1234.5, wall_span_ms=9876.5)
    assert rate["device_fps"] == round(3 / 1.2345, 4) and rate["wall_fps"] == round(3 / 9.8765, 4)
    assert frame_records.throughput(0, device_span_ms=0.0, wall_span_ms=0.0) == {
        "frames": 0, "device_fps": 0.0, "wall_fps": 0.0, "device_span_ms": 0.0, "wall_span_ms": 0.0}


def test_the_summary_holds_the_throughput_it_is_given_and_none_otherwise():
    rate = frame_records.throughput(1, device_span_ms=500.0, wall_span_ms=1000.0)
    kwargs = dict(followers=1, leader_counters=leader_counters(requests=1, results=1), confusion=None,
                  class_names=(), fused_hw=(800, 1200))
    assert frame_records.summarise([record(0, [True])], throughput=rate, **kwargs)["throughput"] == rate
    assert "throughput" not in frame_records.summarise([record(0, [True])], **kwargs)


def test_merge_bytes_sums_the_tallies_of_several_nodes_and_ignores_unknown_types():
    reports = [
        {"sent": {"by_type": {"bnstats": tally(2, 10, 12), "other": tally(1, 1, 1)}}},
        {"sent": {"by_type": {"bnstats": tally(3, 20, 25), "result": tally(1, 6, 7)}}},
        {},
    ]
    merged = frame_records.merge_bytes(reports, "sent")
    assert merged == {"patch_request": tally(0, 0, 0), "result": tally(1, 6, 7), "bnstats": tally(5, 30, 37),
                      "bnaggregate": tally(0, 0, 0), "bncall": tally(0, 0, 0)}
    assert frame_records.merge_bytes(reports, "received")["bnstats"] == tally(0, 0, 0)


def snapshot(sent_types, sent_links, received_types, received_links):
    return {"sent": {"by_type": sent_types, "by_link": sent_links, "by_frame": {"0": sent_types}},
            "received": {"by_type": received_types, "by_link": received_links, "by_frame": {}}}


def test_frame_byte_deltas_sum_to_the_leader_totals_of_the_summary():
    first = snapshot({"patch_request": tally(2, 0, 600)}, {"leader->follower-1": tally(2, 0, 600)},
                     {}, {})
    second = snapshot({"patch_request": tally(4, 0, 1200)}, {"leader->follower-1": tally(4, 0, 1200)},
                      {"result": tally(3, 3 * RESULT_BYTES, 3 * RESULT_PAYLOAD)},
                      {"follower-1->leader": tally(1, RESULT_BYTES, RESULT_PAYLOAD),
                       "follower-2->leader": tally(2, 2 * RESULT_BYTES, 2 * RESULT_PAYLOAD)})
    totals = [frame_records.counter_totals(first), frame_records.counter_totals(second)]
    deltas = [frame_records.counter_delta(totals[0], None), frame_records.counter_delta(totals[1], totals[0])]
    assert deltas[0] == {"sent": {"by_type": {"patch_request": tally(2, 0, 600)},
                                  "by_link": {"leader->follower-1": tally(2, 0, 600)}},
                         "received": {"by_type": {}, "by_link": {}}}
    assert deltas[1]["sent"]["by_type"] == {"patch_request": tally(2, 0, 600)}
    assert deltas[1]["received"]["by_link"]["follower-2->leader"] == tally(2, 2 * RESULT_BYTES, 2 * RESULT_PAYLOAD)
    unchanged = frame_records.counter_delta(totals[1], totals[1])
    assert unchanged == {"sent": {"by_type": {}, "by_link": {}}, "received": {"by_type": {}, "by_link": {}}}

    summary = summarise([record(0, [True, True]), record(1, [True, False])], {**second, "malformed": {}})
    assert summary["leader_bytes"] == totals[1]
    assert "by_frame" not in summary["leader_bytes"]["sent"]
    assert sum_deltas(deltas) == summary["leader_bytes"]


def sum_deltas(deltas):
    """Independent sum of the records' `leader_bytes`, tally by tally."""
    total = {"sent": {"by_type": {}, "by_link": {}}, "received": {"by_type": {}, "by_link": {}}}
    for delta in deltas:
        for direction, views in delta.items():
            for view, tallies in views.items():
                for name, counts in tallies.items():
                    into = total[direction][view].setdefault(name, tally(0, 0, 0))
                    for field, value in counts.items():
                        into[field] += value
    return total


def test_frame_log_writes_one_json_line_per_record(tmp_path):
    log = frame_records.FrameLog(tmp_path / "out")
    log.add({"frame": 0})
    log.add({"frame": 1, "x": [1, 2]})
    assert [json.loads(line) for line in (tmp_path / "out" / "frames.jsonl").read_text().splitlines()] == [
        {"frame": 0}, {"frame": 1, "x": [1, 2]}]
    log.close()
    log.close()
    assert log.records == [{"frame": 0}, {"frame": 1, "x": [1, 2]}]
    in_memory = frame_records.FrameLog(None)
    in_memory.add({"frame": 0})
    in_memory.close()
    assert in_memory.records == [{"frame": 0}]


def test_bytes_per_follower_per_frame_are_whole_bytes_rounded_down():
    records = [record(0, [True, True, True])]
    counters = leader_counters(requests=3, results=3)
    counters["received"]["by_type"]["result"] = tally(3, 3001)
    reports = [follower_counters(1), follower_counters(1)]
    reports[0]["sent"]["by_type"]["bnstats"] = tally(2, 1000)
    reports[1]["sent"]["by_type"]["bnstats"] = tally(2, 1001)
    counters["sent"]["by_type"]["bnaggregate"] = tally(3, 2002)  # the star's: what the followers receive
    per_follower = summarise(records, counters, reports, followers=3)["bytes_per_follower_per_frame"]
    assert per_follower == {"result": 1000, "bnstats": 667, "bnaggregate": 667}
    assert all(type(value) is int for value in per_follower.values())


def test_a_mission_without_cells_or_with_one_pixel_of_truth():
    no_cells = [record(0, []), record(1, [])]
    summary = summarise(no_cells, leader_counters(requests=0, results=0), [follower_counters(0)])
    assert summary["bytes_per_follower_per_frame"] == {"result": 0, "bnstats": 0, "bnaggregate": 0}
    one_pixel = np.zeros((3, 3), dtype=np.int64)
    one_pixel[1, 1] = 1
    summary = summarise(no_cells, leader_counters(requests=0, results=0), confusion=one_pixel)
    assert summary["miou"] == 100.0 and summary["iou_per_class"] == {"a": None, "b": 100.0, "c": None}


def test_frame_log_makes_nested_folders_and_reuses_an_existing_one(tmp_path):
    nested = tmp_path / "runs" / "demo"
    frame_records.FrameLog(nested).close()
    assert (nested / "frames.jsonl").exists()
    again = frame_records.FrameLog(nested)
    again.add({"frame": 0})
    again.close()
    assert (nested / "frames.jsonl").read_text() == '{"frame": 0}\n'


def test_overruns_count_frames_and_stages_and_the_wall_clocks_lag():
    slow = {"leader_inference": {"wall_ms": 500.0, "device_ms": 374.0},
            "follower_inference/follower-1": {"wall_ms": 300.0, "device_ms": 172.0},
            "follower_inference/follower-2": {"wall_ms": 100.0, "device_ms": 172.0},
            "e2e": {"wall_ms": 900.0, "device_ms": 600.0}}
    fast = {"e2e": {"wall_ms": 550.0, "device_ms": 600.0}}
    overruns = summarise([record(0, [True], stages=slow), record(1, [True], stages=fast)],
                         leader_counters(requests=2, results=2))["overruns"]
    assert overruns["frames"] == 1
    assert overruns["per_stage"] == {"e2e": 1, "follower_inference": 1, "leader_inference": 1}
    assert overruns["wall_behind_device_ms"] == 250.0, "300 ms behind, then 50 ms made up"


def test_follower_bytes_of_each_frame_sum_to_the_followers_totals():
    def report(sender, peer):
        bn = tally(1, 71_488, 72_000)
        link = f"{sender}->{peer}"
        return {"sent": {"by_type": {"bnstats": tally(2, 2 * 71_488, 2 * 72_000)},
                         "by_link": {link: tally(2, 2 * 71_488, 2 * 72_000)},
                         "by_frame": {"0": {"bnstats": bn}, "1": {"bnstats": bn}},
                         "by_frame_link": {"0": {link: bn}, "1": {link: bn}}}}

    reports = [report("follower-1", "follower-2"), report("follower-2", "follower-1")]
    records = frame_records.with_follower_bytes([record(0, [True, True]), record(1, [True, True])], reports)
    assert records[1]["follower_bytes"]["sent"]["by_type"]["bnstats"] == tally(2, 2 * 71_488, 2 * 72_000)
    assert records[1]["follower_bytes"]["sent"]["by_link"]["follower-2->follower-1"] == tally(1, 71_488, 72_000)
    summed = {"messages": 0, "data_bytes": 0, "payload_bytes": 0}
    for r in records:
        for field, value in r["follower_bytes"]["sent"]["by_type"]["bnstats"].items():
            summed[field] += value
    totals = frame_records.follower_totals(reports)
    assert summed == totals["sent"]["by_type"]["bnstats"] == tally(4, 4 * 71_488, 4 * 72_000)
    assert totals["received"] == {"by_type": {}, "by_link": {}}
