"""Generate synthetic aerial scenes: images, palette label maps, metadata and a preview sheet.

Scene i of the output is `generate_scene(SEED, first index of SPLIT + START + i, world=WORLD)`,
the same scene that `open_dataset("synthetic:SEED", SPLIT)[START + i]` gives (`districts:SEED`
with `--world districts`). Written under OUT:

  images/<name>.png (or .jpg)   the full-resolution RGB image
  labels/<name>.png             the label map: an indexed PNG, pixel value = class index
  metadata.json                 classes, palette, split, and per scene its index, geo-reference,
                                class shares and generation time
  preview.png                   image | colour-coded labels for the first scenes, with a legend

Examples:
  skyseg-edge scenes --count 4 --seed 0 --out runs/scenes
  skyseg-edge scenes --count 4 --world districts --split val --out runs/districts
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from skyseg_edge.arguments import THREADS_HELP, UsageError, positive_int, size_type

HELP = "generate synthetic aerial scenes (images, labels, metadata, preview)"

#: Size of each half of a preview row (width, height).
PREVIEW_WH = (600, 400)
#: Smallest scene side the generator accepts (`data.scenes`).
MIN_SCENE_SIDE = 64
LEGEND_ROW_PX = 28


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--count", type=int, default=4, help="number of scenes (default: 4)")
    parser.add_argument("--seed", type=int, default=0, help="scene family (default: 0)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument("--world", default="suburban",
                        help="the generated world: suburban (spec synthetic) or districts (default: %(default)s)")
    parser.add_argument(
        "--split",
        choices=("train", "val", "test"),
        default="train",
        help="index range to draw from (default: train)",
    )
    parser.add_argument("--start", type=int, default=0, help="first scene within the split (default: 0)")
    parser.add_argument(
        "--size", type=size_type(MIN_SCENE_SIDE), default=None, metavar="WIDTHxHEIGHT",
        help="scene size (default: 2400x1600)"
    )
    parser.add_argument(
        "--image-format", choices=("png", "jpg"), default="png", help="image file format (default: png)"
    )
    parser.add_argument(
        "--preview",
        type=int,
        default=8,
        metavar="N",
        help="scenes on the preview sheet (default: 8, 0: none)",
    )
    parser.add_argument(
        "--threads", type=positive_int, default=1, help=f"{THREADS_HELP} (default: 1, the one-core timing)"
    )


def _legend(class_names, colors, width: int):
    import cv2
    import numpy as np

    per_row = 5
    rows = -(-len(class_names) // per_row)
    strip = np.full((rows * LEGEND_ROW_PX, width, 3), 255, np.uint8)
    cell = width // per_row
    for k, (name, color) in enumerate(zip(class_names, colors)):
        x, y = (k % per_row) * cell + 6, (k // per_row) * LEGEND_ROW_PX + 5
        cv2.rectangle(strip, (x, y), (x + 18, y + 18), tuple(int(c) for c in color), -1)
        cv2.rectangle(strip, (x, y), (x + 18, y + 18), (0, 0, 0), 1)
        cv2.putText(
            strip, f"{k} {name}", (x + 24, y + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    return strip


def _preview_row(scene):
    import cv2
    import numpy as np

    from skyseg_edge.data.classes import colorize

    image = cv2.resize(scene.image, PREVIEW_WH, interpolation=cv2.INTER_AREA)
    labels = cv2.resize(
        colorize(scene.labels, len(scene.class_names)), PREVIEW_WH, interpolation=cv2.INTER_NEAREST
    )
    row = np.hstack([image, labels])
    cv2.putText(row, scene.name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return row


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from skyseg_edge.data.classes import FLOODNET_CLASSES, IGNORE_COLOR, IGNORE_INDEX, palette
    from skyseg_edge.data.datasets import SYNTHETIC_SPLITS
    from skyseg_edge.data.files import write_label_png
    from skyseg_edge.data.scenes import DEFAULT_SCENE_HW, SCENE_GSD_M, WORLDS, generate_scene
    from skyseg_edge.emulation import set_compute_threads

    if args.count < 0 or args.seed < 0 or args.start < 0:
        raise SystemExit("skyseg-edge scenes: --count, --seed and --start must be non-negative")
    if args.world not in WORLDS:
        raise UsageError("--world", f"unknown world {args.world!r}; valid: {', '.join(WORLDS)}")
    set_compute_threads(args.threads)
    size_hw = args.size or DEFAULT_SCENE_HW
    (args.out / "images").mkdir(parents=True, exist_ok=True)
    (args.out / "labels").mkdir(parents=True, exist_ok=True)
    colors = palette(len(FLOODNET_CLASSES))
    png_palette = np.zeros((256, 3), np.uint8)
    png_palette[: len(colors)] = colors
    png_palette[IGNORE_INDEX] = IGNORE_COLOR

    first = SYNTHETIC_SPLITS[args.split].first_index + args.start
    records, preview_rows, times_ms, cpu_ms = [], [], [], []
    for i in range(args.count):
        index = first + i
        start, start_cpu = time.perf_counter(), time.process_time()
        scene = generate_scene(args.seed, index, size_hw, world=args.world)
        elapsed_ms = 1000 * (time.perf_counter() - start)
        times_ms.append(elapsed_ms)
        cpu_ms.append(1000 * (time.process_time() - start_cpu))
        image_path = args.out / "images" / f"{scene.name}.{args.image_format}"
        label_path = args.out / "labels" / f"{scene.name}.png"
        cv2.imwrite(str(image_path), cv2.cvtColor(scene.image, cv2.COLOR_RGB2BGR))
        write_label_png(label_path, scene.labels, png_palette)
        shares = (
            np.bincount(scene.labels.ravel(), minlength=256)[: len(scene.class_names)] / scene.labels.size
        )
        records.append(
            {
                "name": scene.name,
                "index": index,
                "image": str(image_path.relative_to(args.out)),
                "labels": str(label_path.relative_to(args.out)),
                "geo": {
                    "origin_lat_deg": scene.geo.origin_lat_deg,
                    "origin_lon_deg": scene.geo.origin_lon_deg,
                    "gsd_m": scene.geo.gsd_m,
                },
                "class_share": {n: round(float(s), 6) for n, s in zip(scene.class_names, shares)},
                "generate_ms": round(elapsed_ms, 1),
                "generate_cpu_ms": round(cpu_ms[-1], 1),
            }
        )
        if i < args.preview:
            preview_rows.append(_preview_row(scene))
        print(f"{scene.name}  {elapsed_ms:6.0f} ms  -> {image_path}", flush=True)

    metadata = {
        "generator": "skyseg_edge.data.generate_scene",
        "world": args.world,
        "seed": args.seed,
        "split": args.split,
        "scene_hw": list(size_hw),
        "gsd_m": SCENE_GSD_M,
        "class_names": list(FLOODNET_CLASSES),
        "palette": colors.tolist(),
        "ignore_index": IGNORE_INDEX,
        "scenes": records,
    }
    (args.out / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
    if preview_rows:
        sheet = np.vstack([*preview_rows, _legend(FLOODNET_CLASSES, colors, preview_rows[0].shape[1])])
        cv2.imwrite(str(args.out / "preview.png"), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if records:
        print(
            "class share (mean over the scenes): "
            + ", ".join(
                f"{name} {100 * np.mean([r['class_share'][name] for r in records]):.2f}%"
                for name in FLOODNET_CLASSES
            )
        )
    if times_ms:
        print(
            f"{len(times_ms)} scenes, generation {np.mean(times_ms):.0f} ms mean, {np.max(times_ms):.0f} ms max "
            f"wall clock; {np.mean(cpu_ms):.0f} ms mean, {np.max(cpu_ms):.0f} ms max CPU "
            f"({args.threads} compute thread(s))"
        )
    return 0
