"""Issue a swarm's identities for mutual TLS: a CA and a key and certificate per node.

  skyseg-edge certs --swarm skyseg --followers 3 --out certs/
  skyseg-edge certs --followers 2 --out certs/ --host follower-1=10.77.0.21 --host leader=10.77.0.11

Writes ca.pem (and ca.key: keep it off the UAVs), leader.{pem,key}, follower-N.{pem,key},
router.{pem,key} and replayer.{pem,key} (`skyseg-edge replay --secure`; `--no-replayer`: a swarm
that allows no replay); keys readable by their owner only. Each node then flies with `--secure DIR`
(its own files picked by its role and id). Every certificate names loopback; `--host` adds the
addresses a node listens on elsewhere. See docs/security.md.
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import non_negative_int

HELP = "issue a swarm's CA and per-node keys and certificates (mutual TLS)"


def _host(text: str) -> tuple[str, str]:
    node, sep, address = text.partition("=")
    if not sep or not node or not address:
        raise argparse.ArgumentTypeError(f"expected NODE=ADDRESS such as follower-1=10.77.0.21, got {text!r}")
    return node, address


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--swarm", default="skyseg", help="swarm name, in every certificate (default: %(default)s)")
    parser.add_argument("--followers", type=non_negative_int, default=3, help="followers 1..N (default: %(default)s)")
    parser.add_argument("--out", required=True, help="folder to write the identities into")
    parser.add_argument("--host", type=_host, action="append", default=[], metavar="NODE=ADDRESS",
                        help="an address (IP or DNS name) NODE listens on besides loopback (repeatable)")
    parser.add_argument("--no-replayer", dest="replayer", action="store_false",
                        help="issue no replayer identity: nobody can replay a recording into this swarm")
    parser.add_argument("--valid-days", type=non_negative_int, default=30, help="validity (default: %(default)s days)")


def run(args: argparse.Namespace) -> int:
    from skyseg_edge.certs import issue_swarm

    hosts: dict[str, list[str]] = {}
    for node, address in args.host:
        hosts.setdefault(node, []).append(address)
    nodes = issue_swarm(args.out, swarm=args.swarm, followers=args.followers, hosts=hosts, valid_days=args.valid_days,
                        replayer=args.replayer)
    print(f"wrote the CA and {len(nodes)} identities ({', '.join(nodes)}) to {args.out}")
    return 0
