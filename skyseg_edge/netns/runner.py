"""`deploy netns up | down`: a compose file's services as processes in network namespaces.

`up` reads the compose file and plans every service before it creates anything:
- namespace `<prefix>-<service>` (prefix `skd-<pid of up>`) with the service's `ipv4_address`
  on one bridge (`network.SwarmNetwork`), optionally tbf-shaped;
- command: a `skyseg-edge` image's command runs as `python -m skyseg_edge COMMAND...`, an
  `eclipse/zenoh` service's as `python -m skyseg_edge router COMMAND...` (the router stand-in
  takes zenohd's options); extra arguments given to the runner are appended (the last value of
  an option wins);
- environment: the runner's own without `SKYSEG_*` variables (a container starts without the
  host's settings), `PYTHONUNBUFFERED=1`, then the service's `env_file` and `environment`;
- paths: an argument or variable that starts with a mount's container path is rewritten to the
  host path: a bind mount's source, or `RUN/volumes/<volume>` for a named volume.
Every command is checked first by the `skyseg-edge` parser the caller passes in (nothing here
imports the command line).

Then it writes `RUN/state.json` (the namespaces it is about to make, then every process it
starts), builds the network and starts the services in dependency order, logging to
`RUN/logs/<service>.log`. In the foreground it waits until a service exits (the mission is
over when the leader exits), then tears down; with `detach` it returns and `down` tears down.

Tear-down (also after any failure, Ctrl-C or SIGTERM): SIGTERM every service (SIGKILL after
10 s), read the kernel counters of every link, compare them with the nodes' reports
(`RUN/traffic.json`), delete the namespaces (veth pairs and bridge go with them) and the state.
Logs and volumes stay.
"""

from __future__ import annotations

import argparse
import contextlib
import fnmatch
import io
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from skyseg_edge.atomic import write_json_atomic
from skyseg_edge.netns import processes, traffic
from skyseg_edge.netns.compose import ComposeFile, Service, host_value, read_compose
from skyseg_edge.netns.namespaces import list_namespaces, netns_unavailable_reason
from skyseg_edge.netns.network import Member, SwarmNetwork
from skyseg_edge.emulation.link import parse_link_profile
from skyseg_edge.mission_file import parse_with_mission_file
from skyseg_edge.status import settle_status

NAMESPACE_PREFIX = "skd-"
STATE_FILE = "state.json"
TRAFFIC_FILE = "traffic.json"
_POLL_S = 0.2

#: Where the runner reports progress (print, or a test's collector).
Log = Callable[[str], None]


@dataclass(frozen=True)
class ServicePlan:
    """How one compose service runs: its namespace member, argv, environment and report file."""

    member: Member
    argv: tuple[str, ...]
    environment: Mapping[str, str]
    #: The node's byte-counter report on the host (leader: OUT/leader.json, follower: --report).
    report: str | None


class DeployError(RuntimeError):
    """The runner cannot go on; the message says why."""


def parse_assignments(values: Sequence[str], option: str, compose: ComposeFile) -> dict[str, list[str]]:
    """`PATTERN=VALUE` items (PATTERN matches service names, e.g. `follower-*`) -> service -> its
    VALUEs in the order given."""
    result: dict[str, list[str]] = {}
    for item in values:
        pattern, sep, value = item.partition("=")
        if not sep or not pattern:
            raise DeployError(f"{option} {item!r}: expected SERVICE=VALUE (SERVICE may be a pattern like follower-*)")
        matched = fnmatch.filter(compose.names, pattern)
        if not matched:
            raise DeployError(f"{option} {item!r}: no service matches {pattern!r} ({', '.join(compose.names)})")
        for name in matched:
            result.setdefault(name, []).append(value)
    return result


def _rate_bit_s(service: str, text: str) -> int:
    try:
        return round(parse_link_profile(f"rate={text}").rate_bit_s)
    except ValueError as error:
        raise DeployError(f"--shape {service}={text}: {error}") from None


def _parse_strictly(parser: argparse.ArgumentParser, arguments: list[str], service: str) -> argparse.Namespace:
    """`arguments` parsed by `parser` over the mission file they name (`--config`); DeployError
    with argparse's message if it rejects them."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr):
            return parse_with_mission_file(parser, arguments)
    except SystemExit:
        message = stderr.getvalue().strip().splitlines()
        raise DeployError(f"service {service}: command {shlex.join(arguments)!r} is rejected: "
                          f"{message[-1] if message else 'no command'}") from None


def service_arguments(service: Service, arguments: Sequence[str]) -> list[str]:
    """The `skyseg-edge` arguments that run the service: its command, after `router` for the
    Zenoh router image (`skyseg-edge router` takes zenohd's options)."""
    return ["router", *arguments] if service.is_router else list(arguments)


def check_command(service: Service, arguments: Sequence[str], parser: argparse.ArgumentParser) -> argparse.Namespace:
    """The service's arguments parsed by `parser`, the `skyseg-edge` command line's, as its image
    would take them (nothing runs)."""
    args = _parse_strictly(parser, service_arguments(service, arguments), service.name)
    if args.command is None:
        raise DeployError(f"service {service.name}: the command names no skyseg-edge subcommand")
    return args


#: The leader's report in its output folder (`skyseg-edge leader` writes OUT/leader.json).
LEADER_REPORT = "leader.json"


def _report_path(args: argparse.Namespace) -> str | None:
    if args.command == "leader":
        return str(Path(args.out) / LEADER_REPORT)
    if args.command == "follower":
        return args.report
    return None


def base_environment() -> dict[str, str]:
    """The runner's environment without project settings, as a container would start."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("SKYSEG_")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def plan_services(compose: ComposeFile, run_dir: Path, parser: argparse.ArgumentParser, *,
                  extra_args: Sequence[str] = (), shape: Sequence[str] = ()) -> list[ServicePlan]:
    """Every service's plan, in start order. `parser` is the `skyseg-edge` command line's, which
    checks every command; `extra_args` and `shape` are the runner's `SERVICE=ARGS` and
    `SERVICE=RATE` items (the last rate for a service wins). DeployError if an item or a command
    is rejected."""
    extra = parse_assignments(extra_args, "--extra-args", compose)
    rates = {service: values[-1] for service, values in parse_assignments(shape, "--shape", compose).items()}
    volumes_dir = run_dir / "volumes"
    plans = []
    for service in compose.services:
        added = [part for item in extra.get(service.name, ()) for part in shlex.split(item)]
        arguments = [host_value(part, service, volumes_dir) for part in (*service.command, *added)]
        args = check_command(service, arguments, parser)
        environment = {**base_environment(),
                       **{key: host_value(value, service, volumes_dir) for key, value in service.environment.items()}}
        rate = _rate_bit_s(service.name, rates[service.name]) if service.name in rates else None
        member = Member(service.name, f"{service.address}/{compose.subnet.prefixlen}", rate)
        argv = (sys.executable, "-m", "skyseg_edge", *service_arguments(service, arguments))
        plans.append(ServicePlan(member, argv, environment, None if service.is_router else _report_path(args)))
    return plans


# -- the run folder ------------------------------------------------------------------------


class RunState:
    """`RUN/state.json`: what `up` makes, so that `down` (or the tear-down after a failure) finds it."""

    def __init__(self, run_dir: Path, prefix: str, members: Sequence[Member],
                 reports: Mapping[str, str | None]) -> None:
        self.run_dir = run_dir
        self.prefix = prefix
        self.members = list(members)
        self.reports = dict(reports)
        self.pids: dict[str, int] = {}

    @property
    def network(self) -> SwarmNetwork:
        return SwarmNetwork(self.prefix, self.members)

    def save(self) -> None:
        state = {"prefix": self.prefix, "members": [asdict(member) for member in self.members],
                 "reports": self.reports, "pids": self.pids}
        write_json_atomic(self.run_dir / STATE_FILE, state, indent=1)

    @classmethod
    def load(cls, run_dir: Path) -> RunState | None:
        try:
            state = json.loads((run_dir / STATE_FILE).read_text())
        except FileNotFoundError:
            return None
        loaded = cls(run_dir, state["prefix"], [Member(**member) for member in state["members"]], state["reports"])
        loaded.pids = state["pids"]
        return loaded


# -- up and down ---------------------------------------------------------------------------


def _check_host() -> None:
    reason = netns_unavailable_reason("the namespace runner")
    if reason:
        raise DeployError(reason)


def _check_bind_mounts(compose: ComposeFile) -> None:
    """Every bind mount's source must exist (Docker would mount an empty folder in its place:
    missing certificates would show as a TLS error deep in a node's log)."""
    for service in compose.services:
        for mount in service.mounts:
            if not mount.named_volume and not Path(mount.source).exists():
                hint = (" (issue the swarm's identities first: the `skyseg-edge certs` command in the compose "
                        "file's header)" if mount.target.endswith("/certs") else "")
                raise DeployError(f"service {service.name}: the bind mount source {mount.source} does not "
                                  f"exist{hint}")


def up(compose_path: Path, run_dir: Path, parser: argparse.ArgumentParser, *, extra_args: Sequence[str] = (),
       shape: Sequence[str] = (), detach: bool = False, exit_code_from: str = "leader", log: Log = print) -> int:
    """Plan (`parser` checks every command, see `plan_services`), build and start the swarm; in
    the foreground, wait for the first service to exit and tear down. Returns the exit code of
    `exit_code_from` (1 if another service exits first)."""
    _check_host()
    compose = read_compose(compose_path)
    if exit_code_from not in compose.names:
        raise DeployError(f"--exit-code-from {exit_code_from}: no such service ({', '.join(compose.names)})")
    run_dir = run_dir.resolve()
    if (run_dir / STATE_FILE).exists():
        raise DeployError(f"{run_dir} holds a deployment that is up (or was not torn down): "
                          f"run `skyseg-edge deploy netns down --run-dir {run_dir}` first")
    prefix = f"{NAMESPACE_PREFIX}{os.getpid()}"
    plans = plan_services(compose, run_dir, parser, extra_args=extra_args, shape=shape)
    _check_bind_mounts(compose)
    run_dir.mkdir(parents=True, exist_ok=True)
    for volume in compose.volumes:
        (run_dir / "volumes" / volume).mkdir(parents=True, exist_ok=True)
    state = RunState(run_dir, prefix, [plan.member for plan in plans],
                     {plan.member.service: plan.report for plan in plans})
    state.save()
    popens: dict[str, subprocess.Popen] = {}
    try:
        with _signals_interrupt():
            state.network.create()
            for plan in plans:
                service = plan.member.service
                namespace = state.network.namespace(service)
                popens[service] = processes.start_in_namespace(namespace, plan.argv, plan.environment,
                                                               run_dir / "logs" / f"{service}.log")
                state.pids[service] = popens[service].pid
                state.save()
                log(f"started {service} in {namespace} ({plan.member.address}), pid {popens[service].pid}")
            if detach:
                log(f"up; stop with: skyseg-edge deploy netns down --run-dir {run_dir}")
                return 0
            service, code = _wait_for_first_exit(popens)
        log(f"{service} exited with {code}")
        if service != exit_code_from:
            log(f"{service} exited before {exit_code_from}")
            code = code or 1
        if code:
            log(f"see {run_dir / 'logs' / f'{service}.log'}")
    except KeyboardInterrupt:
        log("interrupted: tearing down")
        code = 130
    except BaseException:
        teardown(state, log=log)
        raise
    teardown(state, log=log)
    for popen in popens.values():
        if popen.poll() is None:  # not in its namespace yet when teardown looked (`ip netns exec` starting)
            popen.kill()
        popen.wait()
    return code


def _wait_for_first_exit(popens: Mapping[str, subprocess.Popen]) -> tuple[str, int]:
    """The first service to exit and its exit code (128 + N if signal N ended it, as a shell says)."""
    while True:
        for service, popen in popens.items():
            code = popen.poll()
            if code is not None:
                return service, 128 - code if code < 0 else code
        time.sleep(_POLL_S)


def down(run_dir: Path, *, log: Log = print) -> int:
    """Tear down the deployment recorded in `run_dir`."""
    _check_host()
    state = RunState.load(run_dir.resolve())
    if state is None:
        log(f"nothing is up in {run_dir} (no {STATE_FILE})")
        return 0
    teardown(state, log=log)
    return 0


def teardown(state: RunState, *, log: Log = print) -> list[traffic.LinkTraffic]:
    """Stop the processes, compare the link counters with the reports, remove the network and
    the state file. Signals are ignored meanwhile, so a second Ctrl-C cannot leave namespaces."""
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    network = state.network
    result: list[traffic.LinkTraffic] = []
    try:
        killed = processes.stop_namespace_processes(network.namespaces)
        if killed:
            log(f"killed after {processes.STOP_GRACE_S:g} s: pids {', '.join(map(str, killed))}")
        present = set(list_namespaces(f"{state.prefix}-"))
        if set(network.namespaces) <= present:
            reports = {service: Path(path) if path else None for service, path in state.reports.items()}
            result = traffic.compare(network.counters(), reports)
            (state.run_dir / TRAFFIC_FILE).write_text(json.dumps([row.to_json() for row in result], indent=1))
            log(traffic.format_traffic(result))
        for path in state.reports.values():  # the leader's report is OUT/leader.json, beside its status
            if path and Path(path).name == LEADER_REPORT:
                settle_status(Path(path).parent, "the leader ended without a final status (deploy netns tear-down)")
    finally:
        network.remove()
        left = list_namespaces(f"{state.prefix}-")
        if not left:
            (state.run_dir / STATE_FILE).unlink(missing_ok=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if left:
        raise DeployError(f"could not delete namespaces {', '.join(left)}; state kept in {state.run_dir}")
    log(f"removed namespaces {state.prefix}-*")
    return result


@contextlib.contextmanager
def _signals_interrupt():
    """SIGINT and SIGTERM raise KeyboardInterrupt, so both tear down. SIGINT gets its handler
    here too: a process started in the background by a non-interactive shell inherits SIGINT
    ignored, and Python then installs none of its own."""

    def interrupt(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
