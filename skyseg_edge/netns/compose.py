"""Read a docker-compose file into the services the network-namespace runner starts.

The runner reproduces what `docker compose up` would run, without a container engine, so it
reads the parts of the compose file that decide a service's process and network:

- `image`: `eclipse/zenoh:<tag>` is the Zenoh router (the runner starts its Python stand-in);
  an image named `skyseg-edge[:tag]` has `skyseg-edge` as its entrypoint;
- `command` (list, or a string split like a shell does), `environment` (map or `KEY=VALUE`
  list; a bare `KEY` takes the caller's value, as compose does) and `env_file`;
- `networks`: exactly one network, with a fixed `ipv4_address` inside that network's
  `ipam.config[0].subnet` (the runner needs every address before anything starts);
- `volumes` in the short syntax `SOURCE:TARGET[:ro]`: a bind mount (`./zenoh`, relative to the
  compose file) or a named volume declared under the top-level `volumes`;
- `depends_on` (list or map): the start order.

Keys that only matter to a container engine (`build`, `healthcheck`, `restart`, ...) and `x-*`
extension fields are ignored; any other key is an error naming the file, the service and the
key, so the runner never silently starts something different from what compose would.
Variable interpolation (`${VAR}`) is not supported: the file must spell its values out.

PyYAML is imported only here, when a file is read (`pip install 'skyseg-edge[deploy]'`).
"""

from __future__ import annotations

import ipaddress
import os
import shlex
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

#: Repository of the Zenoh router image (the runner starts `skyseg-edge router` instead).
ROUTER_IMAGE = "eclipse/zenoh"
#: Repository name of the project's image (its entrypoint is `skyseg-edge`).
NODE_IMAGE = "skyseg-edge"

_TOP_LEVEL_KEYS = {"name", "version", "services", "networks", "volumes"}
_SERVICE_KEYS = {"image", "command", "environment", "env_file", "networks", "volumes", "depends_on"}
#: Service keys that change how a container is built, supervised or labelled, not what runs.
_CONTAINER_ONLY_KEYS = frozenset({
    "build", "healthcheck", "restart", "init", "stop_grace_period", "stop_signal", "labels",
    "logging", "pull_policy", "container_name", "hostname", "tty", "stdin_open",
})  # fmt: skip
_NETWORK_KEYS = {"driver", "ipam", "name"}


class ComposeError(ValueError):
    """The compose file cannot be run by the namespace runner; the message says where and why."""


@dataclass(frozen=True)
class Mount:
    """One `volumes` entry: `source` is an absolute host path (bind) or a volume name."""

    source: str
    target: str
    named_volume: bool


@dataclass(frozen=True)
class Service:
    name: str
    image: str
    command: tuple[str, ...]
    environment: Mapping[str, str]
    address: ipaddress.IPv4Address
    mounts: tuple[Mount, ...]
    depends_on: tuple[str, ...]

    @property
    def repository(self) -> str:
        return split_image(self.image)[0]

    @property
    def tag(self) -> str:
        return split_image(self.image)[1]

    @property
    def is_router(self) -> bool:
        return self.repository == ROUTER_IMAGE


@dataclass(frozen=True)
class ComposeFile:
    path: Path
    network: str
    subnet: ipaddress.IPv4Network
    #: In start order: every service after the services it depends on.
    services: tuple[Service, ...]
    volumes: tuple[str, ...]

    def service(self, name: str) -> Service:
        for service in self.services:
            if service.name == name:
                return service
        raise KeyError(f"{self.path}: no service {name!r} (services: {', '.join(self.names)})")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(service.name for service in self.services)


def split_image(image: str) -> tuple[str, str]:
    """`eclipse/zenoh:1.10.2` -> (`eclipse/zenoh`, `1.10.2`); no tag is `latest`. A registry
    port (`host:5000/name`) is not a tag."""
    repository, sep, tag = image.rpartition(":")
    if not sep or "/" in tag:
        return image, "latest"
    return repository, tag


def read_compose(path: str | Path) -> ComposeFile:
    """The compose file at `path`, checked; raises ComposeError naming what is wrong and where."""
    path = Path(path).resolve()
    try:
        import yaml
    except ImportError:
        raise ComposeError("reading a compose file needs PyYAML: pip install 'skyseg-edge[deploy]'") from None
    try:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise ComposeError(f"cannot read {path}: {error.strerror}") from None
    except yaml.YAMLError as error:
        raise ComposeError(f"{path} is not valid YAML: {error}") from None
    return _Reader(path).compose(document)


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path

    def error(self, where: str, what: str) -> ComposeError:
        return ComposeError(f"{self.path}: {where}: {what}")

    def mapping(self, value: object, where: str) -> dict:
        if not isinstance(value, dict):
            raise self.error(where, f"expected a mapping, got {type(value).__name__}")
        return value

    def check_keys(self, mapping: dict, allowed: set[str], where: str, ignored: frozenset = frozenset()) -> None:
        for key in mapping:
            if not isinstance(key, str):
                raise self.error(where, f"key {key!r} is not a string")
            if key not in allowed and key not in ignored and not key.startswith("x-"):
                raise self.error(where, f"key {key!r} is not supported by the namespace runner")

    def compose(self, document: object) -> ComposeFile:
        document = self.mapping(document, "top level")
        self.check_keys(document, _TOP_LEVEL_KEYS, "top level")
        network, subnet = self.network(document.get("networks"))
        volumes = tuple(self.mapping(document.get("volumes") or {}, "volumes"))
        services_doc = self.mapping(document.get("services"), "services")
        if not services_doc:
            raise self.error("services", "no services")
        services = {
            name: self.service(str(name), self.mapping(body, f"service {name}"), network, subnet, volumes)
            for name, body in services_doc.items()
        }
        addresses: dict[ipaddress.IPv4Address, str] = {}
        for service in services.values():
            if service.address in addresses:
                raise self.error(f"service {service.name}",
                                 f"ipv4_address {service.address} is also {addresses[service.address]}'s")
            addresses[service.address] = service.name
        return ComposeFile(self.path, network, subnet, self.start_order(services), volumes)

    def network(self, networks: object) -> tuple[str, ipaddress.IPv4Network]:
        if networks is None:
            raise self.error("networks", "the namespace runner needs one network with fixed addresses "
                                         "(networks: NAME: ipam: config: [subnet: ...])")
        networks = self.mapping(networks, "networks")
        if len(networks) != 1:
            raise self.error("networks", f"the namespace runner builds one network, the file declares {len(networks)}")
        (name, body), = networks.items()
        where = f"network {name}"
        body = self.mapping(body, where)
        self.check_keys(body, _NETWORK_KEYS, where)
        try:
            subnet_text = body["ipam"]["config"][0]["subnet"]
            return str(name), ipaddress.IPv4Network(subnet_text)
        except (KeyError, IndexError, TypeError):
            raise self.error(where, "needs ipam.config[0].subnet (fixed addresses)") from None
        except ValueError as error:
            raise self.error(where, f"subnet: {error}") from None

    def service(self, name: str, body: dict, network: str, subnet: ipaddress.IPv4Network,
                volumes: tuple[str, ...]) -> Service:
        where = f"service {name}"
        self.check_keys(body, _SERVICE_KEYS, where, ignored=_CONTAINER_ONLY_KEYS)
        image = body.get("image")
        if not isinstance(image, str) or not image:
            raise self.error(where, "needs an image")
        command = self.command(body.get("command"), where)
        service = Service(
            name=name,
            image=image,
            command=command,
            environment={**self.env_files(body.get("env_file"), where),
                         **self.environment(body.get("environment"), where)},
            address=self.address(body.get("networks"), network, subnet, where),
            mounts=tuple(self.mount(entry, volumes, f"{where}: volumes") for entry in body.get("volumes") or ()),
            depends_on=self.depends_on(body.get("depends_on"), where),
        )
        if not service.is_router and service.repository.rsplit("/", 1)[-1] != NODE_IMAGE:
            raise self.error(where, f"image {image!r} is neither {NODE_IMAGE} nor {ROUTER_IMAGE}")
        return service

    def no_interpolation(self, value: str, where: str) -> str:
        if "$" in value:
            raise self.error(where, f"{value!r}: variable interpolation is not supported by the namespace runner")
        return value

    def command(self, command: object, where: str) -> tuple[str, ...]:
        if isinstance(command, str):
            parts = shlex.split(command)
        elif isinstance(command, list) and all(isinstance(part, str | int | float) for part in command):
            parts = [str(part) for part in command]
        elif command is None:
            parts = []
        else:
            raise self.error(where, "command must be a list of strings or a string")
        return tuple(self.no_interpolation(part, f"{where}: command") for part in parts)

    def environment(self, environment: object, where: str) -> dict[str, str]:
        where = f"{where}: environment"
        if environment is None:
            return {}
        if isinstance(environment, list):
            pairs = [item.split("=", 1) if "=" in item else [item, None] for item in environment
                     if isinstance(item, str)]
            if len(pairs) != len(environment):
                raise self.error(where, "list entries must be KEY=VALUE strings")
        else:
            pairs = list(self.mapping(environment, where).items())
        result = {}
        for key, value in pairs:
            if value is None:  # a bare KEY passes the caller's value through, as compose does
                if key in os.environ:
                    result[key] = os.environ[key]
                continue
            if isinstance(value, bool) or not isinstance(value, str | int | float):
                raise self.error(where, f"{key}: value must be a string or a number, got {value!r}")
            result[str(key)] = self.no_interpolation(str(value), f"{where}: {key}")
        return result

    def env_files(self, env_file: object, where: str) -> dict[str, str]:
        files = [env_file] if isinstance(env_file, str) else env_file or []
        result: dict[str, str] = {}
        for name in files:
            file_path = self.path.parent / str(name)
            try:
                lines = file_path.read_text(encoding="utf-8").splitlines()
            except OSError as error:
                raise self.error(f"{where}: env_file", f"cannot read {file_path}: {error.strerror}") from None
            for number, line in enumerate(lines, 1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                key, sep, value = line.partition("=")
                if not sep:
                    raise self.error(f"{where}: env_file {file_path}:{number}", f"expected KEY=VALUE, got {line!r}")
                value = value.strip()
                if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
                    value = value[1:-1]
                result[key.strip()] = value
        return result

    def address(self, networks: object, network: str, subnet: ipaddress.IPv4Network,
                where: str) -> ipaddress.IPv4Address:
        needs = f"needs networks: {{{network}: {{ipv4_address: ...}}}} (a fixed address in {subnet})"
        if not isinstance(networks, dict) or set(networks) != {network}:
            raise self.error(where, needs)
        settings = networks[network]
        if not isinstance(settings, dict) or "ipv4_address" not in settings:
            raise self.error(where, needs)
        try:
            address = ipaddress.IPv4Address(str(settings["ipv4_address"]))
        except ValueError as error:
            raise self.error(where, f"ipv4_address: {error}") from None
        if address not in subnet or address in (subnet.network_address, subnet.broadcast_address):
            raise self.error(where, f"ipv4_address {address} is not a host address of {subnet}")
        return address

    def mount(self, entry: object, volumes: tuple[str, ...], where: str) -> Mount:
        if not isinstance(entry, str):
            raise self.error(where, f"use the short syntax SOURCE:TARGET[:ro], got {entry!r}")
        parts = entry.split(":")
        if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] not in ("ro", "rw")):
            raise self.error(where, f"{entry!r} is not SOURCE:TARGET[:ro]")
        source, target = parts[0], parts[1]
        if not target.startswith("/") or not target.strip("/"):
            raise self.error(where, f"{entry!r}: the target must be an absolute path below /")
        if source.startswith((".", "/", "~")):
            host = (self.path.parent / Path(source).expanduser()).resolve()
            return Mount(str(host), target.rstrip("/"), named_volume=False)
        if source not in volumes:
            raise self.error(where, f"volume {source!r} is not declared under the top-level volumes")
        return Mount(source, target.rstrip("/"), named_volume=True)

    def depends_on(self, depends_on: object, where: str) -> tuple[str, ...]:
        if depends_on is None:
            return ()
        if isinstance(depends_on, dict | list):
            return tuple(str(name) for name in depends_on)
        raise self.error(where, "depends_on must be a list or a mapping")

    def start_order(self, services: dict[str, Service]) -> tuple[Service, ...]:
        ordered: list[Service] = []
        visiting: set[str] = set()

        def visit(name: str, needed_by: str) -> None:
            if any(service.name == name for service in ordered):
                return
            if name not in services:
                raise self.error(f"service {needed_by}", f"depends on {name!r}, which is not a service")
            if name in visiting:
                raise self.error(f"service {name}", "depends_on forms a cycle")
            visiting.add(name)
            for dependency in services[name].depends_on:
                visit(dependency, name)
            visiting.discard(name)
            ordered.append(services[name])

        for name in services:
            visit(name, name)
        return tuple(ordered)


def host_value(value: str, service: Service, volumes_dir: Path) -> str:
    """`value` (an argument or variable) with a leading container path of one of the service's
    mounts replaced by the host path it comes from; named volumes live under `volumes_dir`."""
    for mount in sorted(service.mounts, key=lambda m: len(m.target), reverse=True):
        if value == mount.target or value.startswith(mount.target + "/"):
            source = str(volumes_dir / mount.source) if mount.named_volume else mount.source
            return source + value[len(mount.target) :]
    return value
