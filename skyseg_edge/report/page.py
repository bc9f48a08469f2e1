"""The report page of one mission folder (`skyseg-edge report RUN_DIR`).

Sections: the summary (frames, complete / degraded, followers, mIoU, late and refused messages,
the mission's configuration), IoU per class with the class legend, per-stage latency on both
clocks (chart and table) and every frame's end-to-end latency, bytes per link, the radio's
air time (where the link model kept it busy), the frame gallery
(each frame's picture, its followers' cells in their colours, degraded frames marked), and the
evaluation and bench results found in the folder (`skyseg-edge eval --json RUN_DIR/eval.json`,
`python -m bench ... --out RUN_DIR/bench`). A part the folder does not hold is left out; a
folder with neither `summary.json` nor `frames.jsonl` is no mission (`ReportError`).
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from skyseg_edge.data import FLOODNET_CLASSES, palette
from skyseg_edge.nodes.pictures import follower_colour
from skyseg_edge.nodes.records import FRAME_LOG, read_frame_records
from skyseg_edge.report import charts

#: The files of a mission folder that are not evaluation or bench results.
MISSION_FILES = {"summary.json", "leader.json", "status.json"}
#: Rows of one results table at most (a bench record can hold thousands of samples).
MAX_RESULT_ROWS = 80

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1250px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0 1em; } td, th { border: 1px solid #ddd; padding: .2em .6em; }
th { background: #f4f4f4; text-align: left; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
.legend span { display: inline-block; margin: 0 1em .3em 0; } .chip { display: inline-block; width: 1em;
height: 1em; vertical-align: -.15em; margin-right: .3em; border: 1px solid #888; }
.frame { border: 2px solid #ddd; margin: 1em 0; padding: .5em; } .frame img { width: 100%; height: auto; }
.frame.degraded { border-color: #d62728; } .badge { background: #d62728; color: #fff; padding: 0 .5em;
border-radius: .3em; font-weight: bold; } .note { color: #666; }
"""


class ReportError(ValueError):
    """A folder that holds no mission; the message says why."""


def _load_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except ValueError as error:
        raise ReportError(f"{path} is not JSON: {error}") from None


def _e(value: object) -> str:
    return html.escape(str(value))


def _number(value: object) -> str:
    if isinstance(value, bool) or value is None:
        return _e(value)
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.2f}" if abs(value) < 1e6 else f"{value:,.0f}"
    return _e(value)


def _table(headers: list[str], rows: list[list[object]]) -> str:
    head = "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in headers) + "</tr>" if any(headers) else ""
    body = "".join("<tr>" + "".join(f'<td class="n">{_number(c)}</td>' if isinstance(c, (int, float)) and
                                    not isinstance(c, bool) else f"<td>{_e(c)}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table>{head}{body}</table>"


def _chip(rgb) -> str:
    return f'<span class="chip" style="background: rgb({int(rgb[0])},{int(rgb[1])},{int(rgb[2])})"></span>'


def _chart(svg: str | None) -> str:
    return svg if svg is not None else f'<p class="note">Charts need matplotlib: {_e(charts.INSTALL_HINT)}.</p>'


def class_legend(class_names: list[str]) -> str:
    """Every class with its colour in the maps."""
    colours = palette(len(class_names))
    return '<div class="legend">' + "".join(f"<span>{_chip(colours[i])}{_e(name)}</span>"
                                            for i, name in enumerate(class_names)) + "</div>"


def _summary_section(summary: dict | None, records: list[dict]) -> str:
    if summary is None:
        degraded = sum(r["degraded"] for r in records)
        return (f"<h2>Summary</h2><p>{len(records)} frames, {degraded} degraded (no summary.json: the mission "
                "did not finish)</p>")
    rows = [["frames", summary["frames"]], ["complete", summary["frames_complete"]],
            ["degraded", summary["frames_degraded"]], ["followers", summary["followers"]],
            ["fused map", f"{summary['fused_shape'][1]}x{summary['fused_shape'][0]}"],
            ["late results", summary.get("late_results", 0)]]
    if "miou" in summary:
        rows.append(["mIoU %", summary["miou"]])
    per = summary.get("bytes_per_follower_per_frame", {})
    rows += [[f"{kind} data bytes per follower per frame", value] for kind, value in per.items()]
    refused = {kind: sum(reasons.values()) for kind, reasons in summary.get("rejected", {}).items()}
    rows.append(["refused messages", ", ".join(f"{k} {v}" for k, v in refused.items()) or "none"])
    config = summary.get("config", {})
    shown = ["dataset", "split", "corruption", "severity", "selector", "fusion", "adapt", "grid", "device", "link",
             "pace", "secure", "seed"]
    config_rows = [[name, json.dumps(config[name]) if isinstance(config[name], (list, dict)) else config[name]]
                   for name in shown if name in config]
    return "<h2>Summary</h2>" + _table(["", ""], rows) + ("<h3>Configuration</h3>" + _table(["option", "value"], config_rows)
                                                         if config_rows else "")


def _classes_section(summary: dict | None, class_names: list[str]) -> str:
    text = "<h2>Classes</h2>" + class_legend(class_names)
    if summary and "iou_per_class" in summary:
        colours = palette(len(class_names))
        rows = [[name, summary["iou_per_class"].get(name)] for name in class_names]
        body = "".join(f"<tr><td>{_chip(colours[i])}{_e(n)}</td><td class='n'>{_number(v) if v is not None else '-'}</td></tr>"
                       for i, (n, v) in enumerate(rows))
        text += f"<table><tr><th>class</th><th>IoU %</th></tr>{body}</table>"
    return text


def _latency_section(summary: dict | None, records: list[dict]) -> str:
    text = "<h2>Latency per stage</h2>"
    if summary and summary.get("latency_ms"):
        latency = summary["latency_ms"]
        stages = list(latency)
        text += _chart(charts.stage_latency(stages, [(latency[s]["p50"], latency[s]["p95"]) for s in stages],
                                            [(latency[s]["device_p50"], latency[s]["device_p95"]) for s in stages]))
        text += _table(["stage", "wall p50 ms", "wall p95 ms", "device p50 ms", "device p95 ms"],
                       [[s, latency[s]["p50"], latency[s]["p95"], latency[s]["device_p50"], latency[s]["device_p95"]]
                        for s in stages])
    timed = [r for r in records if "e2e" in r["stages"]]
    if timed:
        text += "<h3>End to end, every frame</h3>" + _chart(charts.frame_latency(
            [r["frame"] for r in timed], [r["stages"]["e2e"]["wall_ms"] for r in timed],
            [r["stages"]["e2e"]["device_ms"] for r in timed], [r["degraded"] for r in timed]))
    return text


def link_rows(summary: dict) -> list[list[object]]:
    """[link, messages, payload bytes sent, payload bytes received] for every link: sent as the
    sender counted them, received as the receiver did (the leader's and the followers' counters)."""
    links: dict[str, list[int]] = {}
    for side in ("leader_bytes", "follower_bytes"):
        for direction, column in (("sent", 1), ("received", 2)):
            for link, tally in summary.get(side, {}).get(direction, {}).get("by_link", {}).items():
                row = links.setdefault(link, [0, 0, 0])
                if direction == "sent":
                    row[0] += tally["messages"]
                row[column] += tally["payload_bytes"]
    return [[link, *values] for link, values in sorted(links.items())]


def _links_section(summary: dict | None) -> str:
    if not summary:
        return ""
    rows = link_rows(summary)
    if not rows:
        return ""
    return ("<h2>Bytes per link</h2>" + _chart(charts.link_bytes([r[0] for r in rows], [r[2] for r in rows]))
            + _table(["link", "messages sent", "payload bytes sent", "payload bytes received"], rows))


def radio_rows(records: list[dict]) -> list[list[object]]:
    """[channel, busy device ms, busy fraction over the mission, busy fraction of the busiest
    frame] for every radio channel of the leader's frame records (`radio`,
    emulation/airtime.py): the mission's fraction is all busy time over all the windows' device
    time (the windows tile the mission), not a mean of the frames' fractions."""
    window_ms = sum(r.get("radio", {}).get("window_device_ms", 0.0) for r in records)
    channels: dict[str, list[float]] = {}
    for record in records:
        for channel in record.get("radio", {}).get("channels", []):
            row = channels.setdefault(channel["channel"], [0.0, 0.0])
            row[0] += channel["busy_ms"]
            row[1] = max(row[1], channel["busy_fraction"])
    return [[name, round(busy, 1), round(busy / window_ms, 4) if window_ms > 0 else 0.0, round(peak, 4)]
            for name, (busy, peak) in sorted(channels.items())]


def _radio_section(records: list[dict]) -> str:
    rows = radio_rows(records)
    if not rows:
        return ""
    profile = next((r["radio"]["link_profile"] for r in records if r.get("radio")), "")
    return (f"<h2>Radio air time</h2><p>The leader's channels under link {_e(profile)}: the fraction of device "
            "time a message was on the air (the leader's own radio or the swarm's channel where the link shares "
            "one).</p>" + _table(["channel", "busy device ms", "busy over the mission", "busiest frame"], rows))


def _gallery_section(run_dir: Path, records: list[dict], class_names: list[str]) -> str:
    text = "<h2>Frames</h2>" + class_legend(class_names)
    text += "<p>Each frame: leader image | coarse | fused | ground truth, the selected cells in their follower's colour.</p>"
    for record in records:
        frame = record["frame"]
        picture = run_dir / "frames" / f"frame-{frame:05d}.png"
        cells = "".join(
            f"<li>{_chip(follower_colour(c['follower']))}follower {c['follower']}: cell ({c['row']}, {c['col']}), "
            f"score {c['score']:.4f}, " + ("arrived" if c["arrived"] else "<b>missing</b>") + "</li>"
            for c in record["cells"])
        badge = ' <span class="badge">DEGRADED</span>' if record["degraded"] else ""
        image = (f'<img alt="frame {frame}" src="data:image/png;base64,{base64.b64encode(picture.read_bytes()).decode()}">'
                 if picture.exists() else '<p class="note">no picture (--no-pictures)</p>')
        text += (f'<div class="frame{" degraded" if record["degraded"] else ""}" id="frame-{frame}">'
                 f"<h3>frame {frame}, scene {record['scene_index']}, mIoU {record['miou']:.2f}%{badge}</h3>{image}"
                 f"<p>followers alive {record['followers_alive']}, flying {record.get('followers_flying', [])}, "
                 f"late results {record['late_results']}</p><ul>{cells}</ul></div>")
    return text


def _flat(value: object, prefix: str = "") -> list[tuple[str, object]]:
    if isinstance(value, dict):
        return [row for key, item in value.items() for row in _flat(item, f"{prefix}.{key}" if prefix else str(key))]
    if isinstance(value, list) and value and all(not isinstance(v, (dict, list)) for v in value) and len(value) <= 8:
        return [(prefix, ", ".join(_number(v) for v in value))]
    if isinstance(value, list):
        return [row for i, item in enumerate(value) for row in _flat(item, f"{prefix}[{i}]")]
    return [(prefix, value)]


def _results_section(run_dir: Path) -> str:
    parts = []
    for path in sorted(run_dir.rglob("*.json")):
        relative = path.relative_to(run_dir)
        if str(relative) in MISSION_FILES or relative.name.startswith("follower-") or relative.parts[0] == "certs":
            continue
        doc = _load_json(path)
        if isinstance(doc, dict) and isinstance(doc.get("tables"), dict):  # skyseg-edge eval --json
            part = f"<h3>Evaluation: {_e(relative)}</h3>"
            for name, rows in doc["tables"].items():
                if rows and isinstance(rows, list) and isinstance(rows[0], dict):
                    headers = list(rows[0])
                    part += f"<h4>{_e(doc.get('titles', {}).get(name, name))}</h4>" + _table(
                        headers, [[row.get(h) for h in headers] for row in rows])
            parts.append(part)
        elif isinstance(doc, dict) and "suite" in doc and "result" in doc:  # python -m bench SUITE
            rows = _flat(doc["result"])
            part = (f"<h3>Bench: {_e(doc.get('title', doc['suite']))} ({_e(relative)})</h3>"
                    + _table(["figure", "value"], [list(r) for r in rows[:MAX_RESULT_ROWS]]))
            if len(rows) > MAX_RESULT_ROWS:
                part += f'<p class="note">{len(rows) - MAX_RESULT_ROWS} more figures in {_e(relative)}</p>'
            for plot in doc.get("plots", []):
                if (path.parent / plot).is_file():
                    data = base64.b64encode((path.parent / plot).read_bytes()).decode()
                    part += f'<img alt="{_e(plot)}" style="max-width: 100%" src="data:image/png;base64,{data}">'
            parts.append(part)
    return "<h2>Evaluation and bench results</h2>" + "".join(parts) if parts else ""


def build_report(run_dir: str | Path) -> str:
    """The report page of the mission in `run_dir` (module docstring)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir} is not a folder")
    summary = _load_json(run_dir / "summary.json")
    try:
        records = read_frame_records(run_dir / FRAME_LOG)
    except ValueError as error:
        raise ReportError(str(error)) from None
    if summary is None and not records:
        raise ReportError(f"{run_dir} holds no mission: no summary.json and no frame records in {FRAME_LOG}")
    leader = _load_json(run_dir / "leader.json") or {}
    class_names = list(leader.get("class_names") or (summary or {}).get("iou_per_class") or FLOODNET_CLASSES)
    degraded = [r["frame"] for r in records if r["degraded"]]
    title = f"skyseg-edge mission {run_dir.name}"
    body = [f"<h1>{_e(title)}</h1>",
            f"<p>{len(records)} frames" + (f", degraded: " + ", ".join(f'<a href="#frame-{f}">{f}</a>' for f in degraded)
                                           if degraded else ", none degraded") + "</p>",
            _summary_section(summary, records), _classes_section(summary, class_names),
            _latency_section(summary, records), _links_section(summary), _radio_section(records),
            _gallery_section(run_dir, records, class_names), _results_section(run_dir)]
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f"<style>{STYLE}</style></head><body>{''.join(body)}</body></html>\n")
