"""Train a UAV role's model on a data set's training split and write its fp16 checkpoint.

Roles: `leader` (SegFormer-B1 on leader views), `follower` (DeepLabv3+ / MobileNetV2 on follower
views of one 2x2 cell), `follower-segformer` (SegFormer-B1 on follower views, for the Seg_*
fusion variants). `all` trains the three in turn. --dataset chooses the data (the synthetic
scenes by default; districts, sdd:PATH, floodnet:PATH): the classes and the camera are the data
set's.
--init starts from pretrained weights on disk: a transformers SegFormer / MiT checkpoint folder
(save_pretrained layout) for the SegFormer roles, torchvision's MobileNetV2 weights file for the
follower, or a checkpoint of this project (fine-tuning a shipped model on another world). Views
are rendered once into --cache-dir; the training state is saved to --work-dir every
--checkpoint-every steps, and --resume carries on from it. The checkpoint lands in the package's
weights/ for the synthetic scenes (weights/districts/ for the world of districts) unless --output
says otherwise (SDD and FloodNet need --output: the shipped checkpoints are never overwritten
with other classes), with the LN/BN source statistics that adaptation starts from.

Examples:
  skyseg-edge train leader
  skyseg-edge train leader --dataset districts --init skyseg_edge/weights/leader-segformer-b1.pt --steps 700 --lr 3e-4
  skyseg-edge train leader --dataset sdd:~/data/sdd --init ~/models/mit-b1 --output sdd-leader.pt
  skyseg-edge train follower --dataset sdd:~/data/sdd --init mobilenet_v2-b0353104.pth --output sdd-follower.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys

from skyseg_edge.arguments import (
    DATASET_HELP,
    THREADS_HELP,
    CommandError,
    UsageError,
    add_deprecated_spelling,
    positive_int,
    size_type,
)

HELP = "train the leader / follower models (synthetic scenes, SDD, FloodNet; from scratch or pretrained)"

#: Per-role defaults that differ from TrainConfig's (learning rate, steps).
ROLE_DEFAULTS = {
    "leader": {},
    "follower": {"lr": 1e-3},
    # Only for the Seg_* fusion variants and the single-UAV SegFormer-B1 baseline: fewer steps.
    "follower-segformer": {"steps": 2000},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("role", choices=["leader", "follower", "follower-segformer", "all"])
    parser.add_argument("--dataset", default="synthetic", help=f"{DATASET_HELP} (default: %(default)s)")
    parser.add_argument("--init", metavar="PATH",
                        help="start from pretrained weights: a transformers SegFormer / MiT checkpoint folder "
                             "(SegFormer roles), torchvision's MobileNetV2 weights file (follower) or a "
                             "checkpoint of this project; default: from scratch")
    parser.add_argument("--steps", type=int, help="optimiser steps (default 3000; follower-segformer 2000)")
    parser.add_argument("--batch-size", type=int, help="crops per step (default 8)")
    parser.add_argument("--crop", type=size_type(), help="training crop WIDTHxHEIGHT (default 256x256)")
    parser.add_argument("--lr", type=float, help="peak learning rate (default 6e-4; follower 1e-3)")
    parser.add_argument("--seed", type=int, help="random seed (default 0)")
    parser.add_argument("--train-scenes", type=int, help="training scenes to render, at most (default 600)")
    parser.add_argument("--val-scenes", type=int, help="validation scenes, at most (default 24)")
    parser.add_argument("--val-every", type=int, help="validate every N steps (default 250)")
    parser.add_argument("--checkpoint-every", type=int, help="save the resumable state every N steps (default 100)")
    parser.add_argument("--threads", type=positive_int, help=f"{THREADS_HELP} (default 2)")
    parser.add_argument("--cache-dir", help="where rendered views are kept (default .cache/views)")
    parser.add_argument("--work-dir", help="where the resumable state is kept (default .cache/train)")
    parser.add_argument("--output", metavar="FILE",
                        help="checkpoint file (default: the package's weights/ file of the role, "
                             "weights/districts/ for --dataset districts)")
    # --out until 0.1; everywhere else --out is a folder.
    add_deprecated_spelling(parser, "--out", "--output", dest="output")
    parser.add_argument("--resume", action="store_true", help="carry on from the saved state of --work-dir")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace, roles: list[str]) -> None:
    """UsageError for values that cannot work, before any view is rendered or model built."""
    from skyseg_edge.data import DatasetError, open_dataset
    from skyseg_edge.models.shipped import ships_weights_for

    if args.output and len(roles) > 1:
        raise UsageError("--output", "names one file; train one role at a time with it")
    try:
        open_dataset(args.dataset, "train")
    except DatasetError as error:
        raise UsageError("--dataset", str(error)) from None
    if not ships_weights_for(args.dataset) and not args.output:
        raise UsageError("--output", f"name the checkpoint file for {args.dataset}: without --output training "
                                     "writes the shipped checkpoint, which the generated worlds' classes are for")
    if args.init:
        from pathlib import Path

        if len(roles) > 1:
            raise UsageError("--init", "pretrained weights fit one role's model; train one role at a time with it")
        args.init = str(Path(args.init).expanduser())
        if not Path(args.init).exists():
            raise UsageError("--init", f"no file or folder {args.init}")


def run(args: argparse.Namespace) -> int:
    from skyseg_edge.emulation import set_compute_threads
    from skyseg_edge.training import TrainConfig, train

    overrides = {
        "steps": args.steps, "batch_size": args.batch_size, "crop_hw": args.crop, "lr": args.lr,
        "seed": args.seed, "train_scenes": args.train_scenes, "val_scenes": args.val_scenes,
        "val_every": args.val_every, "checkpoint_every": args.checkpoint_every, "threads": args.threads,
        "cache_dir": args.cache_dir, "work_dir": args.work_dir, "out": args.output, "dataset": args.dataset,
        "init": args.init,
    }
    roles = list(ROLE_DEFAULTS) if args.role == "all" else [args.role]
    _check(args, roles)
    from skyseg_edge.models.pretrained import PretrainedError

    command = "skyseg-edge " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    for role in roles:
        values = {**ROLE_DEFAULTS[role], **{k: v for k, v in overrides.items() if v is not None}}
        config = dataclasses.replace(TrainConfig(role=role), **values)
        set_compute_threads(config.threads)
        try:
            summary = train(config, resume=args.resume, show_progress=not args.quiet, command=command)
        except PretrainedError as error:
            raise UsageError("--init", str(error)) from None
        except ValueError as error:  # a scene that fails when decoded, no usable scene, a resume that differs
            raise CommandError(str(error)) from None
        print(json.dumps({k: summary[k] for k in ("role", "model", "steps", "train_time_s", "val_miou")}))
        print(f"wrote {config.output_path}")
    return 0
