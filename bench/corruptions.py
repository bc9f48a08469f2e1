"""Our snow, fog and frost against the `imagecorruptions` reference: effect and time per image.

    python -m bench corruptions [--quick]     the suite: 4 images (--quick: 2), 600x400, every corruption
    python -m bench.corruptions [--scenes 4] [--draws 3] [--size 600x400] [--quick] [--corruptions fog]

For every corruption and severity both implementations corrupt the same clean images (leader
captures of synthetic test scenes), and we report the mean absolute change to the clean image
(MAC, in 8-bit levels) and the structural similarity to it (SSIM, scikit-image, 7x7 window), each
averaged over the images and random draws; then the median time per image of each
implementation, the two run interleaved. Frost is compared texture by texture (the reference's
global random state is seeded so that it picks texture j; ours gets texture j alone), with our
procedural textures and with the reference's own files. Results: Markdown on stdout, JSON under
bench/results/ (the suite's record, or bench/results/corruptions.json). imagecorruptions (with
setuptools<81, and `np.float_` restored for its fog) and scikit-image are needed here only.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import statistics
import time
import warnings
from functools import cache, partial
from pathlib import Path

import numpy as np

from bench.harness import Options
from skyseg_edge.arguments import THREADS_HELP
from skyseg_edge.emulation import set_compute_threads

NAME = "corruptions"
TITLE = "Corruptions: ours against the imagecorruptions reference"

RESULTS = Path(__file__).parent / "results" / "corruptions.json"
CORRUPTIONS = ("snow", "fog", "frost")
#: Leader captures, (H, W).
SIZE_HW = (400, 600)
#: Clean images and random draws per image (frost: per texture) of a full run.
SCENES, DRAWS = 4, 3
TEST_SPLIT_FIRST_INDEX = 2_000_000
SCENE_SEED = 0


def _reference():
    """The imagecorruptions module, made importable under numpy 2."""
    if not hasattr(np, "float_"):
        np.float_ = np.float64  # removed in numpy 2; the reference's plasma_fractal uses it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import imagecorruptions
    return imagecorruptions


def clean_images(count: int, size_hw: tuple[int, int]) -> list[np.ndarray]:
    """Leader-style captures (`cv2.INTER_AREA`) of the first synthetic test scenes."""
    import cv2

    from skyseg_edge.data import generate_scene

    images = []
    for i in range(count):
        scene = generate_scene(SCENE_SEED, TEST_SPLIT_FIRST_INDEX + i)
        images.append(cv2.resize(scene.image, (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA))
    return images


def effect(clean: np.ndarray, corrupted: np.ndarray) -> tuple[float, float]:
    """(mean absolute change, SSIM) of a corrupted image against its clean version."""
    from skimage.metrics import structural_similarity

    mac = float(np.abs(corrupted.astype(np.float32) - clean.astype(np.float32)).mean())
    return mac, float(structural_similarity(clean, corrupted, channel_axis=2, data_range=255))


@cache
def seeds_picking(texture: int, count: int, textures: int = 5) -> tuple[int, ...]:
    """Global-random-state seeds for which the reference's frost picks texture `texture` first."""
    seeds = (s for s in itertools.count() if np.random.RandomState(s).randint(textures) == texture)
    return tuple(itertools.islice(seeds, count))


def _ours(image, name, severity, seed, texture=None):
    from skyseg_edge.data.corruptions import corrupt, frost

    rng = np.random.default_rng(seed)
    return (
        frost(image, severity, rng, textures=[texture])
        if texture is not None
        else corrupt(image, name, severity, rng)
    )


def _theirs(image, name, severity, seed):
    np.random.seed(seed)
    return _reference().corrupt(image, corruption_name=name, severity=severity)


def runs(name: str, severity: int, images, draws: int, frost_textures):
    """(clean image, our call, reference call) with matching random choices (frost: the texture)."""
    for k, image in enumerate(images):
        if name == "frost":
            for j, texture in enumerate(frost_textures):
                for seed in seeds_picking(j, draws):
                    yield (
                        image,
                        partial(_ours, image, name, severity, seed, texture),
                        partial(_theirs, image, name, severity, seed),
                    )
        else:
            for d in range(draws):
                seed = 1000 * k + d
                yield (
                    image,
                    partial(_ours, image, name, severity, seed),
                    partial(_theirs, image, name, severity, seed),
                )


def settings(quick: bool, scenes: int = SCENES, draws: int = DRAWS) -> tuple[int, int, tuple[int, ...]]:
    """(images, draws, severities): --quick is 2 images, 1 draw, severities 1, 3, 5."""
    return (2, 1, (1, 3, 5)) if quick else (scenes, draws, (1, 2, 3, 4, 5))


def compare(images, draws: int, severities, names, on_row=lambda row: None) -> list[dict]:
    from skyseg_edge.data.frost_textures import procedural_frost_textures, reference_frost_textures

    rows = []
    variants = {
        "snow": [("ours", None)],
        "fog": [("ours", None)],
        "frost": [
            ("ours", procedural_frost_textures()),
            ("ours, reference textures", reference_frost_textures()),
        ],
    }
    for name in names:
        for label, textures in variants[name]:
            for severity in severities:
                ours_fx, ref_fx, ours_s, ref_s = [], [], [], []
                for clean, ours, ref in runs(name, severity, images, draws, textures):
                    start = time.perf_counter()
                    a = ours()
                    ours_s.append(time.perf_counter() - start)
                    start = time.perf_counter()
                    b = ref()
                    ref_s.append(time.perf_counter() - start)
                    ours_fx.append(effect(clean, a))
                    ref_fx.append(effect(clean, b))
                o, r = np.mean(ours_fx, 0), np.mean(ref_fx, 0)
                rows.append(
                    {
                        "corruption": name,
                        "variant": label,
                        "severity": severity,
                        "samples": len(ours_fx),
                        "mac_ours": float(o[0]),
                        "mac_reference": float(r[0]),
                        "ssim_ours": float(o[1]),
                        "ssim_reference": float(r[1]),
                        "ms_ours": 1000 * statistics.median(ours_s),
                        "ms_reference": 1000 * statistics.median(ref_s),
                    }
                )
                on_row(rows[-1])
    return rows


def measure(options: Options) -> dict:
    import cv2

    cv2.setNumThreads(1)
    scenes, draws, severities = settings(options.quick)
    rows = compare(clean_images(scenes, SIZE_HW), draws, severities, CORRUPTIONS)
    return {"size_wh": [SIZE_HW[1], SIZE_HW[0]], "images": scenes, "draws": draws, "threads": 1, "rows": rows}


def markdown(result: dict) -> str:
    return "\n".join([HEADER, *(_row(row) for row in result["rows"])])


HEADER = (
    "| corruption | severity | MAC ours | MAC ref | SSIM ours | SSIM ref | ms/image ours | ms/image ref | speed-up |\n"
    "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
)


def _row(r: dict) -> str:
    name = r["corruption"] if r["variant"] == "ours" else f"{r['corruption']} ({r['variant']})"
    return (
        f"| {name} | {r['severity']} | {r['mac_ours']:.1f} | {r['mac_reference']:.1f} | {r['ssim_ours']:.3f} | "
        f"{r['ssim_reference']:.3f} | {r['ms_ours']:.1f} | {r['ms_reference']:.1f} | {r['ms_reference'] / r['ms_ours']:.1f}x |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.corruptions", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=SCENES, help=f"clean images (default: {SCENES})")
    parser.add_argument(
        "--draws", type=int, default=DRAWS, help=f"random draws per image (frost: per texture) (default: {DRAWS})"
    )
    parser.add_argument(
        "--size", default=f"{SIZE_HW[1]}x{SIZE_HW[0]}", help="image size WIDTHxHEIGHT (default: the leader's)"
    )
    parser.add_argument("--quick", action="store_true", help="2 images, 1 draw, severities 1, 3, 5")
    parser.add_argument("--threads", type=int, default=1, help=f"{THREADS_HELP} (default: 1)")
    parser.add_argument(
        "--corruptions", default=",".join(CORRUPTIONS), help="comma-separated subset (default: snow,fog,frost)"
    )
    args = parser.parse_args(argv)
    names = [n for n in args.corruptions.split(",") if n]
    set_compute_threads(args.threads)
    w, h = (int(v) for v in args.size.lower().split("x"))
    scenes, draws, severities = settings(args.quick, args.scenes, args.draws)
    images = clean_images(scenes, (h, w))
    print(f"{scenes} images {w}x{h}, {draws} draw(s) each, {args.threads} OpenCV thread(s)\n")
    print(HEADER, flush=True)
    rows = compare(images, draws, severities, names, on_row=lambda row: print(_row(row), flush=True))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "machine": {
                    "platform": platform.platform(),
                    "python": platform.python_version(),
                    "processor": platform.processor(),
                },
                "size_wh": [w, h],
                "images": scenes,
                "draws": draws,
                "threads": args.threads,
                "rows": rows,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"\nwritten {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
