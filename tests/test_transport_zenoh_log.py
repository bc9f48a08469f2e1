"""Counting Zenoh's refusals from its log (transport/zenoh_log.py), on lines in the form Zenoh
1.10 writes them (taken from a secure follower's log with follower 2's certificate breaking its
row: tests/test_security.py checks the counts with real processes)."""

import os
import subprocess
import sys

from skyseg_edge.transport.zenoh_log import ACCESS_TARGET, TLS_TARGET, USER_RUST_LOG, ZenohRefusals

ZID = "cb40fc024ad1270ec6715a8de6b4f359"
NAMED = f"{ZID} on Interface(lo)+CertCommonName(follower-2)+Transport(Tls)+{ZID}"
PRECOMPUTED = ("Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
               "Declare/Undeclare Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber")


def access_line(thread: int, text: str) -> str:
    return (f"\x1b[2m2026-12-18T18:40:10.211296Z\x1b[0m \x1b[35mTRACE\x1b[0m  rx-0 ThreadId({thread}) "
            f"\x1b[2m{ACCESS_TARGET}\x1b[0m\x1b[2m:\x1b[0m {text}\n")


def caching_block(thread: int, key: str, flow: str) -> list[str]:
    return [access_line(thread, f"ACL ({flow}): caching permissions for `{key}` ...")] + [
        access_line(thread, f"{NAMED} is unauthorized to {action} ({flow}) on {key}") for action in PRECOMPUTED]


def test_denied_messages_are_counted_and_precomputed_permissions_are_not():
    lines = [
        *caching_block(5, "skyseg/patch/1", "ingress"),
        *caching_block(5, "skyseg/patch/1", "egress"),
        access_line(14, f"{NAMED} is unauthorized to Put (ingress) on skyseg/bnstats/1/3"),
        access_line(14, f"{NAMED} is authorized to Declare Subscriber (egress) on skyseg/patch/1"),
        access_line(15, f"Using cached result: {ZID} is unauthorized to Put (ingress) on skyseg/patch/1"),
        access_line(15, f"Using cached result: {ZID} is unauthorized to Put (ingress) on skyseg/patch/1"),
        access_line(14, f"{NAMED} is unauthorized to Declare Subscriber (ingress) on skyseg/bnstats/3/*"),
    ]
    refusals = ZenohRefusals()
    for line in lines:
        refusals.read(line)
    assert refusals.snapshot() == {"denied": {"Declare Subscriber (ingress)": 1, "Put (ingress)": 3},
                                   "denied_by": {"follower-2": 4}, "handshakes": 0}


def test_a_precomputed_block_ends_when_an_action_comes_again_on_its_thread():
    """The first message on a key right after its permissions were precomputed is counted."""
    refusals = ZenohRefusals()
    for line in [*caching_block(5, "skyseg/result/3", "ingress"),
                 access_line(5, f"{NAMED} is unauthorized to Put (ingress) on skyseg/result/3")]:
        refusals.read(line)
    assert refusals.snapshot()["denied"] == {"Put (ingress)": 1}


def test_another_threads_line_does_not_end_a_precomputed_block():
    refusals = ZenohRefusals()
    block = caching_block(5, "skyseg/result/3", "ingress")
    for line in [*block[:4], access_line(9, f"{NAMED} is unauthorized to Put (ingress) on skyseg/result/2"),
                 *block[4:]]:
        refusals.read(line)
    assert refusals.snapshot()["denied"] == {"Put (ingress)": 1}


def test_a_cached_decision_is_named_after_a_precomputed_line_of_its_peer():
    refusals = ZenohRefusals()
    for line in [*caching_block(5, "skyseg/result/3", "ingress"),
                 access_line(6, f"Using cached result: {ZID} is unauthorized to Put (ingress) on skyseg/result/3")]:
        refusals.read(line)
    assert refusals.snapshot()["denied_by"] == {"follower-2": 1}


def test_refused_tls_handshakes_are_counted():
    refusals = ZenohRefusals()
    for reason in ("received corrupt message of type InvalidContentType", "received fatal alert: DecryptError"):
        refusals.read(f"2026-12-18T18:41:08.029692Z  WARN acc-0 ThreadId(05) {TLS_TARGET}: {reason}. "
                      "Hint: increase the system open file limit.\n")
    refusals.read(f"2026-12-18T18:41:08.029692Z  INFO acc-0 ThreadId(05) {TLS_TARGET}: something else\n")
    assert refusals.snapshot()["handshakes"] == 2


def test_the_tap_passes_python_output_through_and_keeps_zenoh_lines_it_alone_asked_for():
    """In a child process: the tap on file descriptor 1; what Python prints comes out, a line of
    an access-control target is counted and not printed; RUST_LOG names both targets."""
    script = (
        "import os\n"
        "from skyseg_edge.transport.zenoh_log import ZenohLogTap, ACCESS_TARGET\n"
        "tap = ZenohLogTap.install()\n"
        "print('hello', flush=True)\n"
        f"os.write(1, ('x \\x1b[35mTRACE\\x1b[0m ThreadId(3) ' + ACCESS_TARGET + ': {NAMED} is unauthorized to Put (ingress) on k\\n').encode())\n"
        "import time; time.sleep(0.5)\n"
        "import sys; print(tap.refusals.snapshot()['denied'], flush=True)\n"
        "print(os.environ['RUST_LOG'], file=sys.stderr)\n"
    )
    environ = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", USER_RUST_LOG)}
    done = subprocess.run([sys.executable, "-c", script], env=environ, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "hello"
    assert lines[1:] == ["{'Put (ingress)': 1}"], "counted, and not passed on"
    assert done.stderr.strip() == f"{ACCESS_TARGET}=trace,{TLS_TARGET}=warn"
    # A child of a tapped process (a launcher's node) inherits the tap's RUST_LOG, not the operator's.
    inherited = {**environ, "RUST_LOG": done.stderr.strip(), USER_RUST_LOG: ""}
    done = subprocess.run([sys.executable, "-c", script], env=inherited, capture_output=True, text=True, timeout=60)
    assert done.stdout.splitlines()[1:] == ["{'Put (ingress)': 1}"], "the tap's own lines are still not passed on"
    operator = {**environ, "RUST_LOG": "zenoh=info"}
    done = subprocess.run([sys.executable, "-c", script], env=operator, capture_output=True, text=True, timeout=60)
    assert len(done.stdout.splitlines()) == 3, "with the operator's RUST_LOG every line is passed on"
    assert done.stderr.strip() == f"zenoh=info,{ACCESS_TARGET}=trace,{TLS_TARGET}=warn"


def test_an_insecure_process_started_by_a_tapped_one_gets_the_operators_rust_log_back():
    """A plain node started by a secure process (a launcher, the bench) inherits the tap's
    RUST_LOG; Zenoh would print the lines the tap asked for on its standard output."""
    script = ("import os\n"
              "from skyseg_edge.transport.zenoh_log import ZenohLogTap\n"
              "ZenohLogTap.leave_out()\n"
              "print(repr(os.environ.get('RUST_LOG')))\n")
    environ = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", USER_RUST_LOG)}
    tapped = f"{ACCESS_TARGET}=trace,{TLS_TARGET}=warn"
    for user, expected in (("", "None"), ("zenoh=info", "'zenoh=info'")):
        env = {**environ, "RUST_LOG": ",".join(filter(None, [user, tapped])), USER_RUST_LOG: user}
        done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
        assert done.stdout.strip() == expected, done
