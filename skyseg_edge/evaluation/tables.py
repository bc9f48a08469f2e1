"""The six tables from the runs' scores, and the claims the issue asks the tables to show.

A row holds `method` and one mIoU (percent) per weather column that was run (`clean`, `snow`,
`fog`, `frost`, in that order) plus `mean`, the mean over the corrupted columns present (NaN
when none is). mIoU is taken over the confusion matrix summed over all frames of a run. Some
tables add columns: the overall table the TX2 latency, the followers table the data each
follower sends per frame.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

from skyseg_edge.data import CameraSetup
from skyseg_edge.evaluation.latency import method_latency_ms
from skyseg_edge.evaluation.matrix import Row, Run, Table
from skyseg_edge.evaluation.runs import InferenceLog, RunResult
from skyseg_edge.metrics import mean_iou
from skyseg_edge.world import CLEAN, WEATHERS

MEAN = "mean"
#: Byzantine table: the honest followers' columns are these prefixes + a weather column (or `MEAN`).
HONEST_FOLLOWERS = "followers:"
#: Byzantine table: honest run minus this one, averaged over the weathers run, fused and honest followers.
DROP_FUSED = "drop_fused"
DROP_HONEST_FOLLOWERS = "drop_followers"
#: Byzantine table: peers' BN statistics the followers' BN gates refused, over the weathers run.
BN_REFUSED = "bn_refused"

#: Weather-switch table: per corrupted weather, the adapted row's gain over its unadapted twin at
#: the stream's end, and the frames after the onset it needed to reach half of it
#: (`recovery_frames`). Prefixes of a weather column.
FINAL_GAIN = "gain:"
RECOVERY = "recovery:"
#: The final gain is the mean per-frame gain over this many last frames; `recovery_frames` reads
#: the gain as a moving mean over this many frames (single frames differ by their scene).
FINAL_GAIN_FRAMES = 4
RECOVERY_WINDOW = 3
#: Frames after the onset `recovery_frames` needs.
RECOVERY_MIN_FRAMES = max(FINAL_GAIN_FRAMES, RECOVERY_WINDOW)

#: The paper's deltas (SDD-C, Tables "Overall Performance" and "Comparison with and without
#: Cross-Device TTA"), in mIoU points: SkySeg over the best single-UAV baseline on clean data
#: (50.62 - 44.71) and on the corrupted mean (30.15 - 19.24), and with over without TTA on the
#: corrupted mean ((30.97 + 38.14 + 21.33) / 3 - (21.92 + 25.25 + 17.51) / 3).
PAPER_GAIN_OVER_BEST_BASELINE_CLEAN = 5.91
PAPER_GAIN_OVER_BEST_BASELINE_CORRUPTED = 10.91
PAPER_TTA_GAIN_CORRUPTED = 8.59
#: The paper's deltas per protocol (`eval --protocol`): (over the best baseline on clean data, on
#: the corrupted mean, TTA on the corrupted mean). FloodNet-C's are from its text ("3.31% on
#: FloodNet", "FloodNet-C (severity 3), accuracy improves by an average of 6.45%"); it gives no
#: TTA delta for FloodNet.
PAPER_DELTAS = {
    "sdd": (PAPER_GAIN_OVER_BEST_BASELINE_CLEAN, PAPER_GAIN_OVER_BEST_BASELINE_CORRUPTED, PAPER_TTA_GAIN_CORRUPTED),
    "floodnet": (3.31, 6.45, None),
}

Results = Mapping[str, Mapping[Run, RunResult]]
"""Per weather, each run's result."""


def weather_columns(weathers) -> list[str]:
    """The weathers run, in the tables' column order."""
    return [w for w in WEATHERS if w in weathers]


def miou_columns(row: Row, results: Results) -> dict[str, float]:
    """Percent mIoU per weather of `row`, then the corrupted mean."""
    columns = weather_columns(results)
    values = {w: 100.0 * mean_iou(results[w][row.run].confusions[row.fusion]) for w in columns}
    return _with_mean(values, columns)


def _with_mean(values: dict[str, float], columns: list[str]) -> dict[str, float]:
    corrupted = [values[w] for w in columns if w != CLEAN]
    values[MEAN] = sum(corrupted) / len(corrupted) if corrupted else math.nan
    return values


def frame_mious(result: RunResult, fusion: str | None, first_frame: int = 0) -> list[float]:
    """Percent mIoU of each frame from `first_frame` on."""
    return [100.0 * mean_iou(matrix) for matrix in result.frame_confusions[fusion][first_frame:]]


def recovery_frames(gains: list[float]) -> int | None:
    """Frames after a weather's onset until adaptation recovers: the first n (1-based) at which
    the mean of gains n .. n + RECOVERY_WINDOW - 1 reaches half the final gain (the mean of the
    last FINAL_GAIN_FRAMES). gains: per frame from the onset on, adapted minus unadapted mIoU
    points. None when the final gain is not positive (adaptation recovers nothing)."""
    if len(gains) < RECOVERY_MIN_FRAMES:
        raise ValueError(f"recovery needs at least {RECOVERY_MIN_FRAMES} frames after the onset, got {len(gains)}")
    final = sum(gains[-FINAL_GAIN_FRAMES:]) / FINAL_GAIN_FRAMES
    if final <= 0:
        return None
    for n in range(1, len(gains) - RECOVERY_WINDOW + 2):
        if sum(gains[n - 1:n - 1 + RECOVERY_WINDOW]) / RECOVERY_WINDOW >= final / 2:
            return n
    return None


def _weather_switch_columns(row: Row, results: Results, onset: int) -> dict[str, float]:
    """mIoU per weather over the frames from the onset on; for an adapted row, its final gain
    over its unadapted twin and `recovery_frames` per corrupted weather (NaN for the others, and
    for streams with fewer than RECOVERY_MIN_FRAMES after the onset)."""
    columns = weather_columns(results)
    values = {}
    for w in columns:
        first = 0 if w == CLEAN else onset
        values[w] = 100.0 * mean_iou(sum(results[w][row.run].frame_confusions[row.fusion][first:]))
    values = _with_mean(values, columns)
    twin = dataclasses.replace(row.run, adapt=False)
    for w in columns:
        if w == CLEAN:
            continue
        if row.run.adapt and twin in results[w]:
            gains = [a - b for a, b in zip(frame_mious(results[w][row.run], row.fusion, onset),
                                           frame_mious(results[w][twin], row.fusion, onset))]
            values[f"{FINAL_GAIN}{w}"] = sum(gains[-FINAL_GAIN_FRAMES:]) / FINAL_GAIN_FRAMES
            recovered = recovery_frames(gains) if len(gains) >= RECOVERY_MIN_FRAMES else None
            values[f"{RECOVERY}{w}"] = math.nan if recovered is None else float(recovered)
        else:
            values[f"{FINAL_GAIN}{w}"] = values[f"{RECOVERY}{w}"] = math.nan
    return values


def honest_followers_columns(row: Row, results: Results) -> dict[str, float]:
    """Percent mIoU per weather (then the corrupted mean) of followers 1..n-1 of a byzantine-table
    row, on their own boxes: all but the follower that is faulty in the attacked runs."""
    columns = weather_columns(results)
    honest = range(1, row.run.followers)
    values = {w: 100.0 * mean_iou(sum(results[w][row.run].follower_confusions[i] for i in honest)) for w in columns}
    return _with_mean(values, columns)


def _byzantine_columns(row: Row, results: Results) -> dict[str, float]:
    columns = weather_columns(results)
    fused, followers = miou_columns(row, results), honest_followers_columns(row, results)
    honest_row = dataclasses.replace(row, run=dataclasses.replace(row.run, byzantine=""))
    honest_fused, honest_followers = miou_columns(honest_row, results), honest_followers_columns(honest_row, results)
    return {
        **{f"{HONEST_FOLLOWERS}{k}": v for k, v in followers.items()},
        DROP_FUSED: sum(honest_fused[w] - fused[w] for w in columns) / len(columns),
        DROP_HONEST_FOLLOWERS: sum(honest_followers[w] - followers[w] for w in columns) / len(columns),
        BN_REFUSED: sum(results[w][row.run].bn_refused for w in columns),
    }


def build_table(table: Table, results: Results, *, model_names: Mapping[str, str], setup: CameraSetup,
                log: InferenceLog, onset: int = 0) -> list[dict]:
    """The rows of one table: method, the mIoU columns, and the table's own columns (onset: the
    frame the corrupted streams' weather set in)."""
    rows = []
    for row in table.rows:
        if table.key == "weather_switch":
            rows.append({"method": row.method, **_weather_switch_columns(row, results, onset)})
            continue
        values: dict = {"method": row.method, **miou_columns(row, results)}
        if table.key == "overall":
            values["tx2_latency_ms"] = method_latency_ms(row.run, model_names=model_names, setup=setup, log=log)
        if table.key == "followers":
            refinements = sum(results[w][row.run].refinements for w in results)
            fusion_bytes = sum(results[w][row.run].fusion_data_bytes for w in results)
            bnstats_bytes = sum(results[w][row.run].bnstats_data_bytes for w in results)
            values["fusion_data_bytes"] = fusion_bytes / refinements
            values["bnstats_data_bytes"] = bnstats_bytes / refinements
        if table.key == "byzantine":
            values.update(_byzantine_columns(row, results))
        rows.append(values)
    return rows


def build_tables(tables: tuple[Table, ...], results: Results, **context) -> dict[str, list[dict]]:
    """Every table by key, in the given order (context: see `build_table`)."""
    return {table.key: build_table(table, results, **context) for table in tables}


@dataclass(frozen=True)
class Claim:
    """A statement the tables should support: `delta` (mIoU points) must be above 0, or at
    least 0 where `allow_tie`; `paper_delta` is the paper's figure for it, where it has one."""

    statement: str
    delta: float
    paper_delta: float | None = None
    allow_tie: bool = False

    @property
    def holds(self) -> bool:
        return self.delta >= 0.0 if self.allow_tie else self.delta > 0.0


def _row(rows: list[dict], method: str) -> dict:
    return next(r for r in rows if r["method"] == method)


def claims(tables: Mapping[str, list[dict]], protocol: str = "sdd") -> list[Claim]:
    """The issue's claims on whichever columns were run (a claim needs its column), beside the
    paper's deltas of `protocol` (`PAPER_DELTAS`)."""
    paper_clean, paper_corrupted, paper_tta = PAPER_DELTAS[protocol]
    overall = tables["overall"]
    skyseg, leader_only = _row(overall, "SkySeg L-3F"), _row(overall, "Leader only")
    baselines = [_row(overall, "SegFormer-B1 (single UAV)"), _row(overall, "DeepLabv3+ (single UAV)")]
    adaptation, selectors = tables["adaptation"], tables["selectors"]
    with_tta, without_tta = _row(adaptation, "SkySeg L-3F w/ adaptation"), _row(adaptation, "SkySeg L-3F w/o adaptation")
    attention, random = _row(selectors, "Attention"), _row(selectors, "Random")
    found: list[Claim] = []
    if CLEAN in skyseg:
        found += [
            Claim("SkySeg L-3F above leader only (clean)", skyseg[CLEAN] - leader_only[CLEAN]),
            Claim("SkySeg L-3F above the best single-UAV baseline (clean)",
                  skyseg[CLEAN] - max(b[CLEAN] for b in baselines), paper_clean),
            Claim("Attention selection at least as good as random at L-F (clean)",
                  attention[CLEAN] - random[CLEAN], allow_tie=True),
        ]
    if not math.isnan(skyseg[MEAN]):
        found += [
            Claim("Adaptation raises SkySeg L-3F's corrupted mean", with_tta[MEAN] - without_tta[MEAN],
                  paper_tta),
            Claim("SkySeg L-3F above the best single-UAV baseline (corrupted mean)",
                  skyseg[MEAN] - max(b[MEAN] for b in baselines), paper_corrupted),
            Claim("Attention selection at least as good as random at L-F (corrupted mean)",
                  attention[MEAN] - random[MEAN], allow_tie=True),
        ]
    return found
