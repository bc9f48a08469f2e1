"""Replay a recording: put its wire messages back on Zenoh, byte for byte, as the nodes that sent them.

By default the messages the recording node received are replayed (--direction sent: what it
sent), at the pace they were recorded (--pace fast: as fast as possible; --pace answer: each
recorded result when a live leader asks for its frame and follower). The replayer holds the
liveliness tokens of the nodes it stands in for, and connects like a follower (by default to a
leader on tcp/127.0.0.1:7447). Into a mutually authenticated swarm it connects with the
swarm's replayer identity (--secure DIR: DIR/replayer.pem), which the access list lets replay
followers' results, BN statistics and tokens, and nothing a leader sends (docs/security.md).

Example (a leader re-run against the results a mission's leader received):
  skyseg-edge leader --followers 3 --frames 20 --out runs/rerun &
  skyseg-edge replay runs/demo.mcap --pace answer
"""

from __future__ import annotations

import argparse

from skyseg_edge.arguments import positive_float
from skyseg_edge.transport.options import add_zenoh_arguments

HELP = "replay a recording (--record FILE.mcap) on Zenoh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="FILE.mcap", help="a recording of a leader or a follower")
    parser.add_argument("--pace", choices=("recorded", "fast", "answer"), default="recorded",
                        help="when each message goes out (default: %(default)s)")
    parser.add_argument("--direction", choices=("received", "sent"), default="received",
                        help="replay what the recording node received or what it sent (default: %(default)s)")
    parser.add_argument("--wait-s", type=positive_float, default=60.0,
                        help="seconds to wait for a subscriber (or, with --pace answer, a leader) (default: %(default)s)")
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from skyseg_edge.arguments import CommandError, UsageError

    if not Path(args.recording).is_file():
        raise UsageError("recording", f"no file {args.recording}")
    from skyseg_edge.recording.reader import Recording, RecordingError
    from skyseg_edge.recording.recorder import RecordingUnavailable
    from skyseg_edge.recording.replay import ReplayError, replay
    from skyseg_edge.certs import REPLAYER, identity_files
    from skyseg_edge.transport import FOLLOWER, stop_on_signals
    from skyseg_edge.transport import keys
    from skyseg_edge.transport.options import zenoh_settings
    from skyseg_edge.transport.replay import ReplaySession

    try:
        recording = Recording(args.recording)
    except (RecordingError, RecordingUnavailable) as error:
        raise CommandError(str(error)) from None
    # The swarm's access list, as its nodes carry it (secure: --secure or SKYSEG_ZENOH_SECURE):
    # its name and followers from the recording.
    args.swarm = recording.swarm
    args.followers = max((max(keys.parse_key(m.key).ids, default=0) for m in recording.wire_messages()), default=1)
    if args.secure:
        if not identity_files(args.secure, REPLAYER).certificate.is_file():
            raise UsageError("--secure", f"no {REPLAYER} identity in {args.secure} (issued by `skyseg-edge certs` "
                                         "unless --no-replayer)")
        if any(m.msg_type == "patch_request" for m in recording.wire_messages(args.direction)):
            raise CommandError(f"{args.recording} holds {args.direction} patch requests: a secure swarm grants the "
                               f"{REPLAYER} no patch requests and not the leader's token (docs/security.md)")
    with recording, stop_on_signals() as stop:
        try:
            session = ReplaySession(zenoh_settings(args, FOLLOWER, identity=REPLAYER), swarm=recording.swarm)
        except ConnectionError as error:
            raise CommandError(str(error)) from None
        with session:
            try:
                outcome = replay(recording, session, pace=args.pace, direction=args.direction, stop=stop,
                                 wait_s=args.wait_s)
            except ReplayError as error:
                raise CommandError(str(error)) from None
    put = ", ".join(f"{kind} {count}" for kind, count in sorted(outcome.put.items())) or "nothing"
    line = f"replayed {recording.node}'s {args.direction} messages of swarm {recording.swarm!r}: {put}"
    if args.pace == "answer":
        line += f"; {outcome.unanswered} requests without a recorded result, {outcome.unrequested} results not asked for"
    print(line)
    return 0
