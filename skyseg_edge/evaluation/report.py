"""An evaluation's report: Markdown tables for the terminal, the JSON document, and the git commit.

JSON document:

    {"tables": {"overall": [{"method": ..., "clean": ..., ..., "mean": ..., "tx2_latency_ms": ...}, ...],
                "adaptation": [...], "followers": [... "fusion_data_bytes", "bnstats_data_bytes"],
                "selectors": [...], "fusion": [...], "weights": [...]},
     "titles": {key: title}, "claims": [...], "config": {...}, "git_commit": "..." | null,
     "elapsed_s": {weather: seconds}}

mIoU values are percent, rounded to 2 decimals (the paper's precision); a value that could not be
computed (the mean without a corrupted column) is null.
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform

from skyseg_edge.evaluation.evaluate import Evaluation
from skyseg_edge.evaluation.tables import (
    BN_REFUSED,
    DROP_FUSED,
    DROP_HONEST_FOLLOWERS,
    FINAL_GAIN,
    HONEST_FOLLOWERS,
    MEAN,
    RECOVERY,
    Claim,
    weather_columns,
)
from skyseg_edge.provenance import git_commit

#: Decimals of the percentages in the report (the paper's tables use two).
PERCENT_DECIMALS = 2
LATENCY_DECIMALS = 1

#: Under a table with the latency column: where its figures come from.
LATENCY_NOTE = ("TX2 latency: modelled, not measured: each model's FLOPs at its input size over one "
                "throughput per model family, fixed by the paper's two TX2 calibration points (SegFormer-B1 "
                "and DeepLabv3+ at 600x400, docs/emulation.md); communication not counted, as in the paper.")

#: Column headers of the Markdown tables.
HEADERS = {
    "clean": "Clean", "snow": "Snow", "fog": "Fog", "frost": "Frost", MEAN: "Mean (corrupted)",
    "tx2_latency_ms": "TX2 latency, modelled (ms)", "fusion_data_bytes": "Fusion data (B)",
    "bnstats_data_bytes": "BN-stat data (B)",
    DROP_FUSED: "Drop, fused (points)", DROP_HONEST_FOLLOWERS: "Drop, followers 1-2 (points)",
    BN_REFUSED: "BN statistics refused",
}
HEADERS.update({f"{HONEST_FOLLOWERS}{key}": f"Followers 1-2 {header.lower()}" for key, header in list(HEADERS.items())
                if key in ("clean", "snow", "fog", "frost", MEAN)})
HEADERS.update({f"{FINAL_GAIN}{key}": f"{HEADERS[key]}: final gain (points)" for key in ("snow", "fog", "frost")})
HEADERS.update({f"{RECOVERY}{key}": f"{HEADERS[key]}: frames to half the gain" for key in ("snow", "fog", "frost")})
BYTE_COLUMNS = ("fusion_data_bytes", "bnstats_data_bytes")
#: Columns of counts: integers in JSON and Markdown.
COUNT_COLUMNS = (BN_REFUSED,)

def _rounded(key: str, value):
    if isinstance(value, str):
        return value
    if isinstance(value, float) and math.isnan(value):
        return None
    if key in BYTE_COLUMNS:
        return int(round(value)) if float(value).is_integer() else value
    if key in COUNT_COLUMNS or key.startswith(RECOVERY):
        return int(value)
    if key == "tx2_latency_ms":
        return round(value, 3)
    return round(value, PERCENT_DECIMALS)


def json_tables(tables: dict[str, list[dict]]) -> dict[str, list[dict]]:
    return {key: [{k: _rounded(k, v) for k, v in row.items()} for row in rows] for key, rows in tables.items()}


def json_claims(found: list[Claim]) -> list[dict]:
    return [{"statement": c.statement, "delta": round(c.delta, PERCENT_DECIMALS), "paper_delta": c.paper_delta,
             "holds": c.holds} for c in found]


def document(evaluation: Evaluation, tables: dict[str, list[dict]], found: list[Claim], *,
             weights: dict[str, str], threads: int, quick: bool) -> dict:
    """The JSON document of an evaluation."""
    return {
        "tables": json_tables(tables),
        "titles": {table.key: table.title for table in evaluation.tables},
        "claims": json_claims(found),
        "config": {
            **dataclasses.asdict(evaluation.settings),
            "quick": quick,
            "weights": weights,
            "models": evaluation.model_names,
            "camera": dataclasses.asdict(evaluation.setup),
            "threads": threads,
            "python": platform.python_version(),
            "cpus": len(os.sched_getaffinity(0)),
        },
        "git_commit": git_commit(),
        "elapsed_s": {w: round(s, 1) for w, s in evaluation.elapsed_s.items()},
    }


def _cell(key: str, value) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float) and math.isnan(value):
        return "-"
    if key in BYTE_COLUMNS:
        return f"{value:,.0f}"
    if key in COUNT_COLUMNS or key.startswith(RECOVERY):
        return f"{int(value):,}"
    if key == "tx2_latency_ms":
        return f"{value:.{LATENCY_DECIMALS}f}"
    return f"{value:.{PERCENT_DECIMALS}f}"


def markdown_table(title: str, rows: list[dict]) -> str:
    keys = [k for k in rows[0] if k != "method"]
    header = "| Method | " + " | ".join(HEADERS.get(k, k) for k in keys) + " |"
    rule = "| --- | " + " | ".join("---:" for _ in keys) + " |"
    lines = [f"### {title}", "", header, rule]
    lines += ["| " + " | ".join([row["method"], *(_cell(k, row[k]) for k in keys)]) + " |" for row in rows]
    if "tx2_latency_ms" in keys:
        lines += ["", LATENCY_NOTE]
    return "\n".join(lines)


def markdown_claims(found: list[Claim]) -> str:
    lines = ["### Claims", "", "| Claim | Measured (points) | Paper (points) | Holds |", "| --- | ---: | ---: | --- |"]
    for claim in found:
        paper = "-" if claim.paper_delta is None else f"{claim.paper_delta:+.2f}"
        lines.append(f"| {claim.statement} | {claim.delta:+.2f} | {paper} | {'yes' if claim.holds else 'no'} |")
    return "\n".join(lines)


def markdown(evaluation: Evaluation, tables: dict[str, list[dict]], found: list[Claim]) -> str:
    """Every table (mIoU %, summed confusion over all frames), then the claims."""
    settings = evaluation.settings
    columns = ", ".join(weather_columns(evaluation.results))
    frames = f"{settings.frames} frame{'' if settings.frames == 1 else 's'}"
    grid = "x".join(str(n) for n in settings.grid)
    intro = (f"mIoU (%) on the {settings.split} split of {settings.dataset}, {frames} per weather "
             f"({columns}; severity {settings.severity}), fused {evaluation.setup.fused_hw[1]}x"
             f"{evaluation.setup.fused_hw[0]} map against the ground truth; {grid} selection grid.")
    if settings.onset:
        intro += f" The corrupted streams fly clear until frame {settings.onset}, then into the weather."
    if settings.gradient:
        intro += " The weather thickens across each scene, from none at its west edge to full at its east."
    titles = {table.key: table.title for table in evaluation.tables}
    parts = [intro] + [markdown_table(titles[key], rows) for key, rows in tables.items()]
    if found:
        parts.append(markdown_claims(found))
    return "\n\n".join(parts) + "\n"
