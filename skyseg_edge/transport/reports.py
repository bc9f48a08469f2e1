"""The end-of-mission reports: the part of `Transport` (`transport/session.py`) by which the
leader asks every follower for its counters over Zenoh (`<swarm>/report/<id>`) and each follower
answers (docs/wire-format.md, section 2).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Callable, Mapping

import zenoh

from skyseg_edge.protocol import DecodeError
from skyseg_edge.transport import keys

log = logging.getLogger(__name__)

#: Largest follower report the leader reads (a few kB per frame of counters at most).
MAX_REPORT_BYTES = 4 * 1024 * 1024
#: How often the leader looks for the stop event while it waits for the followers' reports.
_REPORT_POLL_S = 0.05


class ReportQueries:
    """The report queryable and queries of a `Transport` (which this class is mixed into: it uses
    the Transport's session, lock, swarm, members and counters)."""

    def serve_report(self, queries: queue.Queue) -> None:
        """Declare this follower's report queryable (`keys.report_key`). Each query goes to
        `queries`, for the node to answer with `answer_report` once its counters are complete
        (a Zenoh thread must not wait for that); a query beyond the queue's size is refused at once."""
        key = keys.report_key(self.swarm, self.node_id)

        def on_query(query: zenoh.Query) -> None:
            try:
                queries.put_nowait(query)
            except queue.Full:
                query.reply_err(b"too many report queries waiting")
                query.drop()

        with self._lock:
            self._check_open()
            self._subscribers.append(self._session.declare_queryable(key, on_query))

    def answer_report(self, query: zenoh.Query, report: Mapping) -> None:
        """Reply to a report query (`serve_report`) with `report` as JSON, and end the query."""
        try:
            query.reply(keys.report_key(self.swarm, self.node_id), json.dumps(report).encode("utf-8"))
        finally:
            query.drop()

    def collect_reports(self, timeout_s: float, stop: threading.Event | None = None,
                        admit: Callable[[int, dict], None] | None = None) -> dict[int, dict]:
        """Ask every follower of the swarm for its report and wait for the answers (all
        queryables answered, `timeout_s` passed, or `stop` set); the reports by follower id.

        One query per member, on its own key (`<swarm>/report/<id>`): the access list lets
        follower N answer there only, so a query on `<swarm>/report/*` could not be sent to it.
        A reply that is not a member's, larger than `MAX_REPORT_BYTES`, not a JSON object, or that
        `admit(follower_id, report)` refuses (`DecodeError`) is counted as malformed (kind
        `report`) with its reason and left out."""
        pending = {follower_id: self._session.get(keys.report_key(self.swarm, follower_id),
                                                  target=zenoh.QueryTarget.ALL,
                                                  consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s)
                   for follower_id in sorted(self.members or ())}
        reports: dict[int, dict] = {}
        deadline = time.monotonic() + timeout_s
        while pending and time.monotonic() < deadline + 1.0 and not (stop is not None and stop.is_set()):
            replies_now = [(follower_id, replies) for follower_id, replies in pending.items()]
            heard = False
            for follower_id, replies in replies_now:
                try:
                    reply = replies.try_recv()
                except zenoh.ZError:  # its queryables answered, or the query timed out
                    del pending[follower_id]
                    continue
                if reply is None:
                    continue
                heard = True
                if reply.ok is None:
                    log.warning("a follower refused the report query: %s", reply.err.payload.to_string())
                    continue
                try:
                    sender_id, report = self._read_report(reply.ok, admit)
                except DecodeError as error:
                    self.counters.record_malformed(keys.REPORT, error.reason)
                    log.warning("dropped a report on %s (%s): %s", reply.ok.key_expr, error.reason, error)
                    continue
                reports[sender_id] = report
            if not heard:
                time.sleep(_REPORT_POLL_S)
        return reports

    def _read_report(self, sample: zenoh.Sample, admit: Callable[[int, dict], None] | None) -> tuple[int, dict]:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except ValueError as error:
            raise DecodeError(str(error), reason="key") from None
        if parsed.kind != keys.REPORT:
            raise DecodeError(f"not a {keys.REPORT} key", reason="key")
        if self.members is not None and parsed.sender_id not in self.members:
            raise DecodeError(f"follower {parsed.sender_id} is not in the swarm", reason="not_member")
        if len(sample.payload) > MAX_REPORT_BYTES:
            raise DecodeError(f"{len(sample.payload)} bytes, at most {MAX_REPORT_BYTES}", reason="too_large")
        try:
            report = json.loads(sample.payload.to_bytes())
        except ValueError as error:
            raise DecodeError(f"not JSON: {error}") from None
        if not isinstance(report, dict):
            raise DecodeError("not a JSON object")
        if admit is not None:
            admit(parsed.sender_id, report)
        return parsed.sender_id, report
