"""What Zenoh refuses before a node sees it, counted from Zenoh's own log.

Zenoh 1.10 drops a message its access list denies, and a connection whose TLS handshake fails,
inside the session: the Python API offers no count of either, and no sender per sample. Zenoh
logs both, on standard output (file descriptor 1):

- each access decision at TRACE under `zenoh::net::routing::interceptor::access_control`:
  `<zid> on Interface(lo)+CertCommonName(follower-2)+Transport(Tls)+<zid> is unauthorized to
  Put (ingress) on skyseg/result/3`, or `Using cached result: <zid> is unauthorized to ...` for
  a key expression seen before. When Zenoh first meets a key expression it also precomputes the
  permissions of every action on it: a line `ACL (ingress): caching permissions for `KEY` ...`
  followed, on the same thread, by one line per action on KEY, each action once. Those are not
  messages and are not counted: a line of that thread on KEY is one of them until an action
  comes again or another line comes;
- each refused TLS handshake at WARN under `zenoh_link_tls::unicast` (`received corrupt message
  of type InvalidContentType` for plain TCP on a TLS port, `received fatal alert: DecryptError`
  for a certificate of another CA), one per connection attempt.

`ZenohLogTap.install()` (a secure node, before its session opens) asks Zenoh for those two
targets through RUST_LOG and reads file descriptor 1 through a pipe on a thread of its own,
counting the lines (`ZenohRefusals`); at exit it gives the descriptor back and passes on what
is still in the pipe. What RUST_LOG did not ask for is not passed on; with
RUST_LOG set by the user everything is passed on, and the two targets are added to it unless it
names them already. Python's own output on standard output passes through unchanged.
"""

from __future__ import annotations

import atexit
import os
import re
import sys
import threading
from collections import defaultdict

#: The log targets the counts need, at the levels that show the lines.
ACCESS_TARGET = "zenoh::net::routing::interceptor::access_control"
TLS_TARGET = "zenoh_link_tls::unicast"
DIRECTIVES = (f"{ACCESS_TARGET}=trace", f"{TLS_TARGET}=warn")

#: Where the tap keeps the operator's own RUST_LOG ("" for none) for the processes it starts.
USER_RUST_LOG = "SKYSEG_USER_RUST_LOG"

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_CACHING = re.compile(r"ACL \((?:ingress|egress)\): caching permissions for `([^`]*)`")
_DECISION = re.compile(r"is (un)?authorized to (.+?) \((ingress|egress)\) on (\S+)\s*$")
_NAMED = re.compile(r"([0-9a-f]+) on \S*CertCommonName\(([^)]*)\)")
_CACHED = re.compile(r"Using cached result: ([0-9a-f]+) ")
_LEVEL = re.compile(r"\b(?:TRACE|DEBUG|INFO|WARN|ERROR)\b")
_HANDSHAKE = re.compile(r"\bWARN\b.*" + re.escape(TLS_TARGET))


class ZenohRefusals:
    """Counts of refusals read from Zenoh's log lines (thread-safe).

    denied: {"<action> (<flow>)": n}, e.g. {"Put (ingress)": 94}; handshakes: refused TLS
    handshakes; denied_by: {certificate common name: n} (a cached decision names the peer's Zenoh
    id only: its name is the one an earlier line gave that id, else "unknown").
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.denied: dict[str, int] = defaultdict(int)
        self.denied_by: dict[str, int] = defaultdict(int)
        self.handshakes = 0
        self._names: dict[str, str] = {}  # Zenoh id -> certificate common name
        #: thread id -> (key whose permissions it precomputes, the actions listed so far)
        self._caching: dict[str, tuple[str, set[str]]] = {}

    def read(self, line: str) -> None:
        """Count one line of Zenoh's log (with or without its colour codes)."""
        line = _ANSI.sub("", line)
        thread = _THREAD.search(line)
        thread_id = thread.group(1) if thread else ""
        with self._lock:
            if ACCESS_TARGET in line:
                caching = _CACHING.search(line)
                if caching:
                    self._caching[thread_id] = (caching.group(1), set())
                    return
                decision = _DECISION.search(line)
                if decision is None:
                    return
                refused, action, flow, key = decision.groups()
                named, cached = _NAMED.search(line), _CACHED.search(line)
                if named:
                    self._names[named.group(1)] = named.group(2)
                block = self._caching.get(thread_id)
                if block and block[0] == key and action not in block[1] and "Using cached result" not in line:
                    block[1].add(action)
                    return  # one line of the precomputed permissions of `key`
                self._caching.pop(thread_id, None)
                if refused:
                    self.denied[f"{action} ({flow})"] += 1
                    zid = named.group(1) if named else cached.group(1) if cached else ""
                    self.denied_by[self._names.get(zid, "unknown")] += 1
            elif _HANDSHAKE.search(line):
                self.handshakes += 1

    def snapshot(self) -> dict:
        """{"denied": {...}, "denied_by": {...}, "handshakes": n} (the node reports' `zenoh_refused`)."""
        with self._lock:
            return {"denied": dict(sorted(self.denied.items())), "denied_by": dict(sorted(self.denied_by.items())),
                    "handshakes": self.handshakes}


class ZenohLogTap:
    """Zenoh's standard output read through a pipe and counted; one per process, so every secure
    Transport of a process shares its counts (a node has one)."""

    _installed: ZenohLogTap | None = None

    def __init__(self, forward_all: bool):
        self.refusals = ZenohRefusals()
        self.forward_all = forward_all
        self._stdout = os.dup(1)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        self._thread = threading.Thread(target=self._pump, args=(read_fd,), name="zenoh-log", daemon=True)
        self._thread.start()

    @classmethod
    def install(cls) -> ZenohLogTap:
        """The process's tap, installed on first call (before Zenoh's log is initialised)."""
        if cls._installed is None:
            # The operator's RUST_LOG, kept for the node's children (a launcher's nodes), whose
            # RUST_LOG then carries this tap's directives too.
            user = os.environ.setdefault(USER_RUST_LOG, os.environ.get("RUST_LOG", ""))
            missing = [d for d in DIRECTIVES if d.split("=")[0] not in user]
            os.environ["RUST_LOG"] = ",".join(filter(None, [user, *missing]))
            cls._installed = cls(forward_all=bool(user))
            atexit.register(cls._installed.close)
        return cls._installed

    @classmethod
    def leave_out(cls) -> None:
        """For a process without a tap (an insecure node): RUST_LOG back to the operator's, in case
        it was inherited from a tapped process, whose directives would print Zenoh's lines."""
        if cls._installed is None and USER_RUST_LOG in os.environ:
            user = os.environ[USER_RUST_LOG]
            if user:
                os.environ["RUST_LOG"] = user
            else:
                os.environ.pop("RUST_LOG", None)

    def close(self, timeout_s: float = 2.0) -> None:
        """Give file descriptor 1 back and pass on what is still in the pipe (at exit)."""
        sys.stdout.flush()
        os.dup2(self._stdout, 1)  # the pipe's last writer: the pump reads to its end
        self._thread.join(timeout_s)

    def _pump(self, read_fd: int) -> None:
        pending = b""
        with open(read_fd, "rb", buffering=0) as pipe:
            while chunk := pipe.read(65536):
                pending += chunk
                *lines, pending = pending.split(b"\n")
                for raw in lines:
                    self._line(raw + b"\n")
        if pending:
            self._line(pending)

    def _line(self, raw: bytes) -> None:
        text = raw.decode("utf-8", "replace")
        try:
            self.refusals.read(text)
        except Exception:  # a count lost, never the node's output
            pass
        plain = _ANSI.sub("", text)
        ours = (ACCESS_TARGET in plain or TLS_TARGET in plain) and _LEVEL.search(plain) is not None
        if self.forward_all or not ours:
            os.write(self._stdout, raw)
