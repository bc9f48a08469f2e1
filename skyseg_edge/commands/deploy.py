"""Deployment tools: the compose swarm in network namespaces, and the container health check.

  skyseg-edge deploy netns up     run deploy/docker-compose.yml's services as processes, one
                                  network namespace each on one bridge, `skyseg-edge router`
                                  for the eclipse/zenoh service; waits for the first service to
                                  exit (the leader, when its mission is done), then tears down
  skyseg-edge deploy netns up -d  start and return; `down` stops
  skyseg-edge deploy netns down   stop the services, compare kernel and node byte counters,
                                  delete the namespaces
  skyseg-edge deploy health       exit 0 if this node's Zenoh listen endpoints accept connections
  skyseg-edge deploy image        build the node image with docker or podman; --offline: from a
                                  wheelhouse and a local Debian base, without any network

The namespace runner needs root and iproute2. Example (random-init checkpoints, 3 frames):

  skyseg-edge deploy netns up --run-dir runs/netns --extra-args 'leader=--frames 3' \\
      --extra-args 'leader=--leader-weights runs/w/leader.pt' \\
      --extra-args 'follower-*=--follower-weights runs/w/follower.pt'
"""

from __future__ import annotations

import argparse
import sys

from skyseg_edge.arguments import add_log_level_arguments

HELP = "build the node image; run the compose swarm in network namespaces; container health check"

DEFAULT_COMPOSE = "deploy/docker-compose.yml"
DEFAULT_RUN_DIR = "runs/deploy-netns"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="deploy_action", metavar="ACTION", required=True)
    netns = actions.add_parser("netns", help="the compose swarm in network namespaces (root)")
    netns_actions = netns.add_subparsers(dest="netns_action", metavar="ACTION", required=True)

    up = netns_actions.add_parser("up", help="build the namespaces and start every service")
    up.add_argument("-f", "--file", default=DEFAULT_COMPOSE, help="compose file (default: %(default)s)")
    up.add_argument("--run-dir", default=DEFAULT_RUN_DIR,
                    help="state, logs/ and volumes/ of this deployment (default: %(default)s)")
    up.add_argument("-d", "--detach", action="store_true", help="start and return; stop with `down`")
    up.add_argument("--extra-args", action="append", default=[], metavar="SERVICE=ARGS",
                    help="append ARGS to the command of SERVICE (a name or a pattern such as follower-*); "
                         "repeatable")
    up.add_argument("--shape", action="append", default=[], metavar="SERVICE=RATE",
                    help="tbf-shape SERVICE's link to RATE (e.g. 24mbit, counting Ethernet framing) in both "
                         "directions; SERVICE may be a pattern; repeatable")
    up.add_argument("--exit-code-from", default="leader", metavar="SERVICE",
                    help="the service whose exit ends the run and gives its exit code (default: %(default)s)")

    down = netns_actions.add_parser("down", help="stop the services and delete the namespaces")
    down.add_argument("--run-dir", default=DEFAULT_RUN_DIR, help="the deployment's run folder (default: %(default)s)")

    health = actions.add_parser("health", help="check that this node's Zenoh listen endpoints accept connections")
    health.add_argument("--endpoint", action="append", metavar="ENDPOINT",
                        help="endpoint to check (repeatable; default: SKYSEG_ZENOH_LISTEN, else the "
                             "SKYSEG_ZENOH_CONFIG or ZENOH_CONFIG file's listen endpoints)")
    image = actions.add_parser("image", help="build the node image with docker or podman (offline with --offline)")
    image.add_argument("--offline", action="store_true",
                       help="make the wheelhouse (deploy/wheels/) and the Debian base image if missing, then "
                            "build with no network")
    image.add_argument("--tag", default="skyseg-edge:0.1.0", help="the image's name (default: %(default)s)")
    image.add_argument("--base-image", default="localhost/skyseg-base:bookworm",
                       help="offline: the base image, made with debootstrap if the engine lacks it "
                            "(default: %(default)s)")
    image.add_argument("--engine", choices=("docker", "podman"),
                       help="container engine (default: docker if its daemon answers, else podman)")
    image.add_argument("--mirror", help="offline: the Debian mirror for debootstrap (default: debootstrap's)")
    image.add_argument("--context", default=".", help="the build context, with the Dockerfile (default: %(default)s)")
    for action in (up, down, health, image):  # the option of every command, also at the end of these
        add_log_level_arguments(action)


def run(args: argparse.Namespace) -> int:
    if args.deploy_action == "health":
        return _health(args)
    if args.deploy_action == "image":
        return _image(args)
    from pathlib import Path

    from skyseg_edge.netns import runner
    from skyseg_edge.netns.compose import ComposeError

    try:
        if args.netns_action == "up":
            return runner.up(Path(args.file), Path(args.run_dir), args._parser, extra_args=args.extra_args,
                             shape=args.shape, detach=args.detach, exit_code_from=args.exit_code_from)
        return runner.down(Path(args.run_dir))
    except (ComposeError, runner.DeployError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except RuntimeError as error:  # a failed ip / tc command, named in the message
        print(f"error: {error}", file=sys.stderr)
        return 1


def _health(args: argparse.Namespace) -> int:
    from skyseg_edge import health

    endpoints = args.endpoint or health.listen_endpoints()
    problems = health.check(endpoints)
    for problem in problems:
        print(f"unhealthy: {problem}", file=sys.stderr)
    if not problems:
        print(f"healthy: {', '.join(endpoints) or 'no listen endpoint configured'}")
    return 1 if problems else 0


def _image(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyseg_edge import image

    try:
        steps = image.build(Path(args.context), offline=args.offline, tag=args.tag, base=args.base_image,
                            engine=args.engine, mirror=args.mirror, say=lambda line: print(line, flush=True))
    except image.ImageError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(f"built {args.tag} in {sum(s.seconds for s in steps):.0f} s")
    return 0
