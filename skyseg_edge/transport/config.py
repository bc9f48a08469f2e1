"""Zenoh configuration, decided in one place and overridable from the environment.

Precedence, lowest first: project defaults < JSON5 config file < environment variables <
explicit values (the command line). A setting left `None` here is "not set at this layer".

Project defaults: mode `peer`, listen on `tcp/127.0.0.1:0` (loopback, any free port), gossip
scouting on, no connect endpoints. With an identity (`tls`), mutual TLS on every link: the node
listens on `tls/127.0.0.1:0`, presents its certificate, accepts only peers whose certificate the
swarm's CA signed, and checks the name of each peer it connects to. Two Zenoh features are forced off whatever the file says,
unless an environment variable allows them (then the file, or Zenoh's own default, decides):
- multicast scouting (`SKYSEG_ZENOH_ALLOW_MULTICAST=1`): it would send beyond loopback;
- shared memory (`SKYSEG_ZENOH_ALLOW_SHM=1`): Zenoh 1.10 enables it by default and then carries
  large payloads between processes of one host through 16 MiB pools in /dev/shm. A UAV's radio
  never can, the pools of a killed process stay behind, and Docker's default /dev/shm is 64 MiB.
A config file that leaves one of them on (Zenoh's default is on) is overridden with a warning
(`overridden_file_settings`, logged when a session opens).

Environment variables:
    SKYSEG_ZENOH_MODE             peer | client | router
    SKYSEG_ZENOH_LISTEN           comma-separated endpoints, e.g. tcp/127.0.0.1:7447
    SKYSEG_ZENOH_CONNECT          comma-separated endpoints
    SKYSEG_ZENOH_CONFIG           path of a JSON5 Zenoh config file
    ZENOH_CONFIG                  the same, Zenoh's own variable: read when SKYSEG_ZENOH_CONFIG is unset
    SKYSEG_ZENOH_ALLOW_MULTICAST  1 to let multicast scouting follow the file / Zenoh default
    SKYSEG_ZENOH_ALLOW_SHM        1 to let shared memory follow the file / Zenoh default
An empty variable counts as unset.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from collections.abc import Mapping, Sequence

import zenoh

from skyseg_edge.certs import IdentityFiles

ENV_MODE = "SKYSEG_ZENOH_MODE"
ENV_LISTEN = "SKYSEG_ZENOH_LISTEN"
ENV_CONNECT = "SKYSEG_ZENOH_CONNECT"
ENV_CONFIG = "SKYSEG_ZENOH_CONFIG"
#: Zenoh's own config-file variable, the fallback of ENV_CONFIG.
ENV_ZENOH_CONFIG = "ZENOH_CONFIG"
ENV_ALLOW_MULTICAST = "SKYSEG_ZENOH_ALLOW_MULTICAST"
ENV_ALLOW_SHM = "SKYSEG_ZENOH_ALLOW_SHM"

MODES = ("peer", "client", "router")
DEFAULT_MODE = "peer"
#: Loopback only, any free port: a node that is only dialled out from still accepts peers
#: that gossip discovered, and nothing listens on an outside interface.
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
LOOPBACK_HOST = "127.0.0.1"
_MULTICAST_KEY = "scouting/multicast/enabled"
_SHM_KEY = "transport/shared_memory/enabled"


def loopback_endpoint(port: int, protocol: str = "tcp") -> str:
    """The Zenoh endpoint `<protocol>/127.0.0.1:<port>` (`tcp`, or `tls` for a secure swarm)."""
    return f"{protocol}/{LOOPBACK_HOST}:{port}"


def free_loopback_ports(count: int) -> list[int]:
    """`count` distinct TCP ports free on 127.0.0.1 right now (bound together, then released)."""
    sockets = [socket.socket(socket.AF_INET, socket.SOCK_STREAM) for _ in range(count)]
    try:
        for sock in sockets:
            sock.bind((LOOPBACK_HOST, 0))
        return [sock.getsockname()[1] for sock in sockets]
    finally:
        for sock in sockets:
            sock.close()


def _check_endpoint(endpoint: object) -> str:
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ValueError(f"{endpoint!r} is not an endpoint like tcp/127.0.0.1:7447")
    return endpoint


def parse_endpoints(text: str) -> tuple[str, ...]:
    """'tcp/10.0.0.1:7447, tcp/10.0.0.2:7447' -> the endpoints; ValueError on one that is not."""
    return tuple(_check_endpoint(part.strip()) for part in text.split(",") if part.strip())


def _endpoints(value: Sequence[str] | None, name: str) -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, str):
        raise TypeError(f"{name} must be a sequence of endpoints, not a string")
    try:
        return tuple(_check_endpoint(endpoint) for endpoint in value)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def _split_env(environ: Mapping[str, str], name: str) -> tuple[str, ...] | None:
    return parse_endpoints(environ.get(name, "")) or None


def _read_config_file(path: str) -> zenoh.Config:
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as error:
        raise ValueError(f"cannot read Zenoh config file {path}: {error}") from None


@dataclasses.dataclass(frozen=True)
class ZenohSettings:
    """How a node joins the Zenoh network; `to_zenoh_config()` turns it into a `zenoh.Config`.

    `None` means "not set here": the config file's value, else the project default.
    """

    mode: str | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    config_file: str | None = None
    gossip: bool | None = None
    allow_multicast: bool = False
    allow_shared_memory: bool = False
    #: This node's identity for mutual TLS (`certs.identity_files`); every endpoint is then `tls/`.
    tls: IdentityFiles | None = None

    def __post_init__(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"Zenoh mode must be one of {MODES}, got {self.mode!r}")
        object.__setattr__(self, "listen", _endpoints(self.listen, "listen"))
        object.__setattr__(self, "connect", _endpoints(self.connect, "connect"))
        if self.tls is not None:
            for endpoint in (*(self.listen or ()), *(self.connect or ())):
                if not endpoint.startswith("tls/"):
                    raise ValueError(f"a secure node's endpoints are tls/..., got {endpoint!r}")

    @classmethod
    def from_env(
        cls,
        base: ZenohSettings | None = None,
        environ: Mapping[str, str] = os.environ,
    ) -> ZenohSettings:
        """`base` (default: all unset) with the SKYSEG_ZENOH_* variables that are set on top
        (the config file: SKYSEG_ZENOH_CONFIG, else ZENOH_CONFIG)."""
        base = base or cls()
        return dataclasses.replace(
            base,
            mode=environ.get(ENV_MODE, "").strip() or base.mode,
            listen=_split_env(environ, ENV_LISTEN) or base.listen,
            connect=_split_env(environ, ENV_CONNECT) or base.connect,
            config_file=(environ.get(ENV_CONFIG, "").strip() or environ.get(ENV_ZENOH_CONFIG, "").strip()
                         or base.config_file),
            allow_multicast=base.allow_multicast or environ.get(ENV_ALLOW_MULTICAST, "").strip() == "1",
            allow_shared_memory=base.allow_shared_memory or environ.get(ENV_ALLOW_SHM, "").strip() == "1",
        )

    def with_overrides(
        self,
        *,
        mode: str | None = None,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
        config_file: str | None = None,
    ) -> ZenohSettings:
        """These settings with the given explicit (command-line) values on top; `None` keeps."""
        changes = {"mode": mode, "listen": listen, "connect": connect, "config_file": config_file}
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_zenoh_config(self) -> zenoh.Config:
        """The session config: the file (if any), the set values and the defaults on top of it,
        multicast scouting and shared memory off unless allowed."""
        return self._build()[0]

    def overridden_file_settings(self) -> list[str]:
        """One sentence per feature the config file leaves on and the project turns off (empty
        without a file): what a node warns about when it opens its session."""
        return self._build()[1]

    def _build(self) -> tuple[zenoh.Config, list[str]]:
        config = _read_config_file(self.config_file) if self.config_file else zenoh.Config()
        builtin = zenoh.Config()
        overridden: list[str] = []

        def file_sets(key: str) -> bool:
            return config.get_json(key) != builtin.get_json(key)

        def put(key: str, value: object) -> None:
            try:
                config.insert_json5(key, json.dumps(value))
            except zenoh.ZError as error:
                raise ValueError(f"invalid Zenoh setting {key} = {value!r}: {error}") from None

        if self.mode is not None or not file_sets("mode"):
            put("mode", self.mode or DEFAULT_MODE)
        default_listen = DEFAULT_LISTEN if self.tls is None else tuple(e.replace("tcp/", "tls/", 1) for e in DEFAULT_LISTEN)
        if self.listen is not None or not file_sets("listen/endpoints"):
            put("listen/endpoints", list(self.listen if self.listen is not None else default_listen))
        if self.connect is not None:
            put("connect/endpoints", list(self.connect))
        if self.gossip is not None or not file_sets("scouting/gossip/enabled"):
            put("scouting/gossip/enabled", True if self.gossip is None else self.gossip)
        for key, feature, allowed, variable in (
            (_MULTICAST_KEY, "multicast scouting", self.allow_multicast, ENV_ALLOW_MULTICAST),
            (_SHM_KEY, "shared memory", self.allow_shared_memory, ENV_ALLOW_SHM),
        ):
            if allowed:
                continue
            if self.config_file and json.loads(config.get_json(key)) is True:
                overridden.append(f"the Zenoh config file {self.config_file} leaves {feature} on ({key}); "
                                  f"turned off (set {variable}=1 to keep it on)")
            put(key, False)
        if self.tls is not None:
            ca, key, certificate = (str(path) for path in self.tls)
            put("transport/link/tls", {
                "root_ca_certificate": ca, "enable_mtls": True, "verify_name_on_connect": True,
                "listen_private_key": key, "listen_certificate": certificate,
                "connect_private_key": key, "connect_certificate": certificate,
            })
        return config, overridden
