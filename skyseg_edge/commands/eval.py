"""Reproduce the paper's evaluation tables with the in-process pipeline over a stream of test scenes.

For every weather (clean and the corruptions, at one severity) the runs fly the same scenes in
order; test-time adaptation carries over from frame to frame, as in flight, and every run starts
each weather from fresh models. Prints six Markdown tables (mIoU %, on the fused map, 1200x800
in the SDD setting):

  overall     single-UAV SegFormer-B1 and DeepLabv3+ at 1200x800, leader only, SkySeg L-3F, TX2 latency
  adaptation  test-time adaptation off vs on
  followers   L-F, L-2F, L-3F with the fusion and BN-stat data each follower sends per frame
  selectors   attention, random, order, reverse, entropy, oracle (at L-F)
  fusion      Seg_Rep, Seg_Prob, Hyb_Rep, Hyb_Prob (at L-3F)
  weights     stage weights (0.1,0.2,0.3,0.4), (0.25 x4), (0.4,0.3,0.2,0.1) (at L-F)

and the claims they should show; writes the JSON document (--json PATH) and a PNG beside it
(`--json -`: the document on standard output in place of the tables, and no PNG).
`--quick` is a smoke-sized run of the six tables and of the four that isolate a mechanism
(mechanisms, LN forms, selectors on the grid, weather switch). `--token-scores` instead compares the per-token attention scores
at L-F on the validation split (the choice of the default is never made on the test split).
`--byzantine` instead flies L-3F with follower 3 sharing wrong BN statistics (extreme values,
sign flips, a stale replay), each under the paper's mean, the mean behind the BN gate (a node's
default) and the median behind it, beside the honest runs: the fused mIoU, followers 1 and 2's
own, each row's drop against the honest run and the statistics the gates refused.
`--bn-aggregations` compares the BN aggregation rules on honest L-3F runs (validation split: it
chose the default).
`--wires` compares the result wires on L-3F runs: the paper's int16 + float32 result and the
compact one (`--wire compact`), whose 4-bit confidence the leader fuses as bin midpoints.
`--mechanisms` isolates each adaptation mechanism: L-3F with the followers' BN exchange against
local statistics only, and the single-UAV baselines with their own test-time adaptation beside
the paper's unadapted ones.
`--ln-forms` compares the readings of the paper's LN adaptation (per channel, scalar, the
LayerNorm normalising with the running scalar statistics, off) on the leader alone and at L-3F;
run it on the validation split to choose, on the test split to report.
`--selectors` compares attention, random, entropy and oracle selection at L-F and at L-3F on the
evaluation's grid (`--grid 3x3`: where three followers leave most cells to the leader).
`--weather-switch` flies streams from clear into each weather at frame `--onset` (default: a
quarter of the frames), with and without adaptation: mIoU after the onset, each adapted row's
final gain and the frames it needed to reach half of it.

`--protocol sdd` (the default) is the paper's SDD-C protocol: 600x400 captures, severity 5;
`--protocol floodnet` its FloodNet-C one: 400x300 captures, severity 3. `--gradient` makes the
weather thicken across each scene from west to east, so followers over different cells see
different shifts.

Examples:
  skyseg-edge eval
  skyseg-edge eval --quick --json runs/eval-quick/eval.json
  skyseg-edge eval --split val --token-scores
  skyseg-edge eval --byzantine --frames 8
  skyseg-edge eval --split val --bn-aggregations
  skyseg-edge eval --wires --frames 8
  skyseg-edge eval --mechanisms --frames 8
  skyseg-edge eval --split val --ln-forms
  skyseg-edge eval --selectors --grid 3x3 --corruptions clean
  skyseg-edge eval --weather-switch --corruptions snow,fog,frost --frames 32 --onset 8
  skyseg-edge eval --protocol floodnet --quick
"""

from __future__ import annotations

import argparse
from pathlib import Path

from skyseg_edge.arguments import (
    DATASET_HELP,
    STDOUT,
    THREADS_HELP,
    add_json_argument,
    non_negative_int,
    positive_int,
    write_json_output,
)
from skyseg_edge.config import parse_grid
from skyseg_edge.data import WEATHERS

HELP = "reproduce the paper's evaluation tables (overall, adaptation, followers, selectors, fusion, weights)"

#: Frames per weather of the default run: sized to finish within 15 minutes on 2 cores.
DEFAULT_FRAMES = 16
#: `--weather-switch` by default: longer streams (alpha 0.05 keeps half the old statistics for
#: 14 frames), the weather setting in after a quarter of them.
WEATHER_SWITCH_FRAMES = 32
WEATHER_SWITCH_ONSET_SHARE = 0.25
#: `--protocol`: the paper's two evaluation protocols, (camera, severity): SDD-C at severity 5,
#: FloodNet-C at severity 3 ("SDD-C uses severity level 5, and FloodNet-C uses level 3").
PROTOCOLS = {"sdd": ("sdd", 5), "floodnet": ("floodnet", 3)}
#: `--quick`: a smoke test that finishes within 2 minutes on 2 cores.
QUICK_FRAMES = 2
QUICK_WEATHERS = ("clean", "fog")
DEFAULT_JSON = "runs/eval/eval.json"
DEFAULT_TOKEN_SCORES_JSON = "runs/eval/token-scores.json"
DEFAULT_BYZANTINE_JSON = "runs/eval/byzantine.json"
DEFAULT_BN_AGGREGATIONS_JSON = "runs/eval/bn-aggregations.json"
DEFAULT_WIRES_JSON = "runs/eval/wires.json"
DEFAULT_MECHANISMS_JSON = "runs/eval/mechanisms.json"
DEFAULT_LN_FORMS_JSON = "runs/eval/ln-forms.json"
DEFAULT_SELECTORS_JSON = "runs/eval/selectors.json"
DEFAULT_WEATHER_SWITCH_JSON = "runs/eval/weather-switch.json"
#: The weight option of each checkpoint role.
WEIGHT_OPTIONS = {
    "leader": "leader_weights",
    "follower": "follower_weights",
    "follower-segformer": "follower_segformer_weights",
}


def _weathers(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    unknown = [n for n in names if n not in WEATHERS]
    if not names or unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f"expected distinct names from {','.join(WEATHERS)} separated by commas, got {text!r}")
    return names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", default="synthetic", help=f"{DATASET_HELP} (default: %(default)s)")
    parser.add_argument("--split", choices=("val", "test"), default=None,
                        help="data split (default: test; val with --token-scores and --bn-aggregations)")
    parser.add_argument("--frames", type=positive_int, default=None,
                        help=f"scenes per weather (default: {DEFAULT_FRAMES}; {QUICK_FRAMES} with --quick)")
    parser.add_argument("--corruptions", type=_weathers, default=None, metavar="LIST",
                        help=f"weathers to run (default: {','.join(WEATHERS)}; "
                             f"{','.join(QUICK_WEATHERS)} with --quick)")
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default="sdd",
                        help="the paper's protocol: sdd (600x400 captures, severity 5) or floodnet (400x300, "
                             "severity 3) (default: %(default)s)")
    parser.add_argument("--severity", type=int, default=None, choices=range(1, 6), metavar="1-5",
                        help="corruption severity (default: the protocol's)")
    parser.add_argument("--grid", type=parse_grid, default=(2, 2), help="selection grid ROWSxCOLS (default: 2x2)")
    parser.add_argument("--onset", type=non_negative_int, default=None,
                        help="frame at which the corrupted streams' weather sets in, clear before it "
                             "(default: 0; a quarter of the frames with --weather-switch)")
    parser.add_argument("--gradient", action="store_true",
                        help="the weather thickens across each scene, from none at its west edge to full at its east")
    parser.add_argument("--seed", type=int, default=0, help="seed of captures and random selection (default: 0)")
    add_json_argument(parser, f"the document, the figure beside it as .png (default: {DEFAULT_JSON})")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke-sized run: {QUICK_FRAMES} frames, {','.join(QUICK_WEATHERS)}; without a "
                             "table option also the tables that isolate a mechanism")
    special = parser.add_mutually_exclusive_group()
    special.add_argument("--token-scores", action="store_true",
                         help="compare the per-token attention scores at L-F instead (validation split)")
    special.add_argument("--byzantine", action="store_true",
                         help="one byzantine follower at L-3F instead, under the mean, the mean + BN gate "
                              "and the median + BN gate")
    special.add_argument("--bn-aggregations", action="store_true",
                         help="compare the BN aggregation rules at L-3F instead (validation split)")
    special.add_argument("--mechanisms", action="store_true",
                         help="each adaptation mechanism isolated instead: L-3F with and without the BN "
                              "exchange, the single-UAV baselines with and without their own adaptation")
    special.add_argument("--ln-forms", action="store_true",
                         help="compare the readings of the leader's LN adaptation instead (choose on --split val)")
    special.add_argument("--selectors", action="store_true",
                         help="compare the selectors at L-F and L-3F on the --grid instead")
    special.add_argument("--weather-switch", action="store_true",
                         help="streams flying from clear into each weather at --onset instead, with and without "
                              "adaptation: mIoU after the onset and the frames adaptation needs to recover")
    special.add_argument("--wires", action="store_true",
                         help="compare the result wires (--wire paper, compact) at L-3F instead")
    parser.add_argument("--leader-weights", default="", help="leader checkpoint (default: the shipped one)")
    parser.add_argument("--follower-weights", default="", help="DeepLabv3+ follower checkpoint (default: the shipped one)")
    parser.add_argument("--follower-segformer-weights", default="",
                        help="SegFormer-B1 follower checkpoint, also the single-UAV SegFormer-B1 (default: the shipped one)")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help=f"{THREADS_HELP} (default: the libraries' own, all cores)")
    parser.add_argument("--scene-cache", default="", help="keep generated scenes in this folder (default: a temporary one)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _weights(args: argparse.Namespace, roles: list[str]) -> dict[str, str]:
    """The checkpoint of each role: the explicit one, else the one shipped for --dataset."""
    from skyseg_edge.models import shipped_weights

    paths = {}
    for role in roles:
        option = WEIGHT_OPTIONS[role]
        path = Path(getattr(args, option) or shipped_weights(role, args.dataset))
        if not path.is_file():
            raise SystemExit(f"error: no {role} checkpoint at {path}; train one with `skyseg-edge train {role}` "
                             f"or pass --{option.replace('_', '-')}")
        paths[role] = str(path)
    return paths


def evaluation_settings(args: argparse.Namespace):
    """The `EvaluationSettings` the options ask for: the split, frames and onset each table option
    implies, the protocol's camera and severity; SystemExit with one error line where they cannot
    be flown."""
    from skyseg_edge.evaluation import EvaluationSettings
    from skyseg_edge.evaluation.tables import RECOVERY_MIN_FRAMES

    chooses_default = args.token_scores or args.bn_aggregations
    split = args.split or ("val" if chooses_default else "test")
    if chooses_default and split != "val":
        option = "--token-scores" if args.token_scores else "--bn-aggregations"
        raise SystemExit(f"error: {option} chooses a default: run it on the validation split (--split val)")
    frames = args.frames or (QUICK_FRAMES if args.quick else WEATHER_SWITCH_FRAMES if args.weather_switch
                             else DEFAULT_FRAMES)
    onset = args.onset if args.onset is not None else (
        int(frames * WEATHER_SWITCH_ONSET_SHARE) if args.weather_switch else 0)
    if args.weather_switch and frames - onset < RECOVERY_MIN_FRAMES:
        raise SystemExit(f"error: --weather-switch needs at least {RECOVERY_MIN_FRAMES} frames after the onset "
                         f"(--frames {frames}, --onset {onset})")
    camera, protocol_severity = PROTOCOLS[args.protocol]
    return EvaluationSettings(
        dataset=args.dataset,
        split=split,
        frames=frames,
        weathers=args.corruptions or (QUICK_WEATHERS if args.quick else WEATHERS),
        severity=args.severity or protocol_severity,
        seed=args.seed,
        scene_cache=args.scene_cache,
        camera=camera,
        grid=args.grid,
        onset=onset,
        gradient=args.gradient,
    )


def run(args: argparse.Namespace) -> int:
    import torch

    from skyseg_edge.data import DatasetError
    from skyseg_edge.emulation import set_compute_threads
    from skyseg_edge.evaluation import (
        BN_AGGREGATION_TABLE,
        BYZANTINE_TABLE,
        LN_FORMS_TABLE,
        MECHANISMS_TABLE,
        QUICK_TABLES,
        SELECTOR_GRID_TABLE,
        TABLES,
        TOKEN_SCORE_TABLE,
        WEATHER_SWITCH_TABLE,
        WIRE_TABLE,
        EvaluationError,
        build_tables,
        claims,
        evaluate,
        load_checkpoints,
        roles_needed,
        runs_of,
    )
    from skyseg_edge.evaluation.figure import table_panel, write_figure
    from skyseg_edge.evaluation.report import HEADERS, document, markdown
    from skyseg_edge.evaluation.tables import MEAN, weather_columns

    if args.threads:
        set_compute_threads(args.threads)
    # Each table option: its table and where its document goes by default.
    special = {
        "token_scores": (TOKEN_SCORE_TABLE, DEFAULT_TOKEN_SCORES_JSON),
        "byzantine": (BYZANTINE_TABLE, DEFAULT_BYZANTINE_JSON),
        "bn_aggregations": (BN_AGGREGATION_TABLE, DEFAULT_BN_AGGREGATIONS_JSON),
        "wires": (WIRE_TABLE, DEFAULT_WIRES_JSON),
        "mechanisms": (MECHANISMS_TABLE, DEFAULT_MECHANISMS_JSON),
        "ln_forms": (LN_FORMS_TABLE, DEFAULT_LN_FORMS_JSON),
        "selectors": (SELECTOR_GRID_TABLE, DEFAULT_SELECTORS_JSON),
        "weather_switch": (WEATHER_SWITCH_TABLE, DEFAULT_WEATHER_SWITCH_JSON),
    }
    chosen = [table for option, (table, _) in special.items() if getattr(args, option)]
    tables = tuple(chosen) or (QUICK_TABLES if args.quick else TABLES)
    settings = evaluation_settings(args)
    weights = _weights(args, roles_needed(runs_of(tables)))
    try:
        checkpoints = load_checkpoints(weights, list(weights))
        evaluation = evaluate(settings, checkpoints, tables, show_progress=not args.quiet)
    except (EvaluationError, DatasetError) as error:
        raise SystemExit(f"error: {error}") from None
    rows = build_tables(tables, evaluation.results, model_names=evaluation.model_names, setup=evaluation.setup,
                        log=evaluation.log, onset=settings.onset)
    found = [] if chosen else claims(rows, protocol=args.protocol)
    doc = document(evaluation, rows, found, weights=weights, threads=torch.get_num_threads(), quick=args.quick)
    if args.json == STDOUT:
        write_json_output(STDOUT, doc, allow_nan=False)
        return 0
    print(markdown(evaluation, rows, found))
    json_path = Path(args.json or next((path for option, (_, path) in special.items() if getattr(args, option)),
                                       DEFAULT_JSON))
    write_json_output(str(json_path), doc, allow_nan=False)
    columns = weather_columns(settings.weathers) + ([MEAN] if set(settings.weathers) - {"clean"} else [])
    titles = {table.key: table.title for table in tables}
    figure_keys = tuple(titles) if chosen else ("overall", "adaptation")
    panels = [table_panel(titles[key], rows[key], columns, HEADERS) for key in figure_keys]
    figure_path = write_figure(json_path.with_suffix(".png"), panels)
    print(f"wrote {json_path} and {figure_path}")
    return 0
