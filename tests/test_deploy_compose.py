"""The deployment files and the namespace runner's planning, without root: compose file,
Zenoh JSON5 files, Dockerfile, compose reader errors, path mapping, health check, traffic."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import ipaddress
import json
import os
import re
import socket
from pathlib import Path

import pytest

from skyseg_edge import health
from skyseg_edge.cli import build_parser
from skyseg_edge.mission_file import parse_with_mission_file
from skyseg_edge.netns import runner, traffic
from skyseg_edge.netns.compose import ComposeError, host_value, read_compose, split_image
from skyseg_edge.netns.network import LinkCounters
from skyseg_edge.transport.options import zenoh_settings
from skyseg_edge.transport import ZenohSettings
from skyseg_edge.transport.access import access_control
from skyseg_edge.transport.config import ENV_SECURE
from skyseg_edge.certs import identity_files
from skyseg_edge.commands.router import router_settings

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
ZENOH_PORT = 7447
#: Where every service finds the swarm's identities.
CERTS_TARGET = "/etc/skyseg/certs"


@pytest.fixture(scope="module")
def compose():
    return read_compose(COMPOSE)


def node_services(compose):
    return [service for service in compose.services if not service.is_router]


def test_compose_has_the_router_the_leader_and_three_followers(compose):
    assert set(compose.names) == {"router", "leader", "follower-1", "follower-2", "follower-3"}
    assert compose.names[0] == "router"  # every UAV depends on it
    assert compose.volumes == ("results",)


def test_router_image_is_the_release_of_the_installed_eclipse_zenoh(compose):
    router_service = compose.service("router")
    assert router_service.repository == "eclipse/zenoh"
    assert router_service.tag == importlib.metadata.version("eclipse-zenoh")
    assert "eclipse-zenoh>=1.10,<1.11" in (ROOT / "pyproject.toml").read_text()


def parsed_command(service, tmp_path):
    """The service's command parsed as its node would, over the mission file it mounts."""
    return parse_with_mission_file(build_parser(), [host_value(part, service, tmp_path) for part in service.command])


def test_every_service_command_is_accepted_by_its_parser(compose, tmp_path):
    parser = build_parser()
    commands = {}
    for service in node_services(compose):
        args = parsed_command(service, tmp_path)
        commands[service.name] = args
        assert service.repository == "skyseg-edge"
    assert parser.parse_args(["router", *compose.service("router").command]).command == "router"
    assert commands["leader"].command == "leader"
    followers = {name: args for name, args in commands.items() if name != "leader"}
    assert all(args.command == "follower" for args in followers.values())
    assert sorted(args.id for args in followers.values()) == [1, 2, 3]
    assert all(name == f"follower-{args.id}" for name, args in followers.items())
    assert commands["leader"].followers == len(followers)
    results = [args.out for args in commands.values() if args.command == "leader"]
    results += [str(Path(args.report).parent) for args in followers.values()]
    assert set(results) == {str(tmp_path / "results" / "mission")}, "one folder of the results volume"


def test_runner_checks_every_command_with_the_cli(compose, tmp_path):
    plans = runner.plan_services(compose, tmp_path, build_parser())
    assert [plan.member.service for plan in plans] == list(compose.names)


def test_every_uav_listens_on_its_own_address_and_connects_to_the_router(compose, monkeypatch):
    router_service = compose.service("router")
    router_endpoint = f"tls/{router_service.address}:{ZENOH_PORT}"
    router_config = host_value(build_parser().parse_args(["router", *router_service.command]).config,
                               router_service, Path("/unused"))
    router_zenoh = json.loads(str(ZenohSettings(config_file=router_config, allow_multicast=True).to_zenoh_config()))
    assert router_zenoh["mode"] == "router"
    assert router_zenoh["listen"]["endpoints"] == [router_endpoint]
    assert router_zenoh["scouting"]["multicast"]["enabled"] is False
    assert router_zenoh["scouting"]["gossip"]["enabled"] is True
    parser = build_parser()
    for service in node_services(compose):
        for key in [key for key in os.environ if key.startswith("SKYSEG_")]:
            monkeypatch.delenv(key)
        for key, value in service.environment.items():
            monkeypatch.setenv(key, host_value(value, service, Path("/unused")).replace(
                str(ROOT / "deploy" / "certs"), "/unused-certs"))
        args = parser.parse_args(list(service.command))
        # allow_multicast: read the file's own multicast setting instead of the forced one
        settings = dataclasses.replace(zenoh_settings(args, args.command), allow_multicast=True)
        config = json.loads(str(settings.to_zenoh_config()))
        assert config["mode"] == "peer", service.name
        assert config["listen"]["endpoints"] == [f"tls/{service.address}:{ZENOH_PORT}"], service.name
        assert config["connect"]["endpoints"] == [router_endpoint], service.name
        assert config["scouting"]["multicast"]["enabled"] is False, service.name
        assert config["scouting"]["gossip"]["enabled"] is True, service.name
        tls = config["transport"]["link"]["tls"]
        assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True, service.name
        assert tls["listen_certificate"] == f"/unused-certs/{service.name}.pem", service.name
        assert config["access_control"]["default_permission"] == "deny", service.name


def test_compose_flies_mutual_tls_with_the_access_list_of_the_table(compose):
    """The certificates are mounted into every service; the router's file carries the TLS files
    of that mount and exactly the access list the table generates for the compose swarm."""
    for service in compose.services:
        certs = [mount for mount in service.mounts if mount.target == CERTS_TARGET]
        assert certs and not certs[0].named_volume and certs[0].source == str(ROOT / "deploy" / "certs"), service.name
        assert service.environment[ENV_SECURE] == CERTS_TARGET, service.name
    router_file = ROOT / "deploy" / "zenoh" / "router.json5"
    router_zenoh = json.loads(str(ZenohSettings(config_file=str(router_file)).to_zenoh_config()))
    generated = ZenohSettings(tls=identity_files(CERTS_TARGET, "router"), access_control=access_control("skyseg", 3))
    assert router_zenoh["access_control"] == json.loads(generated.to_zenoh_config().get_json("access_control")), \
        "regenerate the access_control block of router.json5 from the table"
    tls = router_zenoh["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True
    assert tls["listen_certificate"] == f"{CERTS_TARGET}/router.pem"
    assert tls["root_ca_certificate"] == f"{CERTS_TARGET}/ca.pem"


def test_the_router_stand_in_takes_its_identity_from_the_variable(tmp_path):
    args = build_parser().parse_args(["router", "--config", str(ROOT / "deploy" / "zenoh" / "router.json5")])
    settings = router_settings(args, environ={ENV_SECURE: str(tmp_path)})
    tls = json.loads(str(settings.to_zenoh_config()))["transport"]["link"]["tls"]
    assert tls["listen_certificate"] == str(tmp_path / "router.pem")
    assert tls["listen_private_key"] == str(tmp_path / "router.key")
    assert router_settings(args, environ={}).tls is None


def test_addresses_are_host_addresses_of_the_subnet(compose):
    addresses = [service.address for service in compose.services]
    assert len(set(addresses)) == len(addresses)
    for address in addresses:
        assert address in compose.subnet
        assert address not in (compose.subnet.network_address, compose.subnet.network_address + 1)  # docker's gateway
    assert compose.subnet == ipaddress.IPv4Network("10.77.0.0/24")


def test_dockerfile_pins_cpu_torch_runs_unprivileged_and_checks_health():
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^ARG BASE_IMAGE=python:3\.11-slim$", dockerfile, re.M)
    assert re.search(r"^FROM \$\{BASE_IMAGE\}$", dockerfile, re.M)
    assert re.search(r"^ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu$", dockerfile, re.M)
    assert 'pip install torch==2.13.0 --index-url "$TORCH_INDEX"' in dockerfile
    # Offline, nothing comes from an index: torch and the package from the mounted wheelhouse.
    assert "pip install --no-index --find-links /wheels torch==2.13.0 skyseg-edge==0.1.0" in dockerfile
    assert "--mount=type=bind,source=deploy/wheels,target=/wheels" in dockerfile
    assert (ROOT / "deploy" / "wheels" / "README.md").is_file()
    assert '"torch>=2.2,<2.14"' in (ROOT / "pyproject.toml").read_text()
    users = re.findall(r"^USER (\S+)$", dockerfile, re.M)
    assert users and users[-1] not in ("root", "0")
    assert re.search(r'^ENTRYPOINT \["skyseg-edge"\]$', dockerfile, re.M)
    (healthcheck,) = re.findall(r'CMD \["skyseg-edge", (.*)\]$', dockerfile, re.M)
    args = build_parser().parse_args(json.loads(f"[{healthcheck}]"))
    assert (args.command, args.deploy_action) == ("deploy", "health")
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ignored[ignored.index("*") + 1 :][:4] == ["!pyproject.toml", "!README.md", "!skyseg_edge/",
                                                     "!deploy/wheels/"]


def healthcheck_args(service_body):
    test = service_body["healthcheck"]["test"]
    assert test[:2] == ["CMD", "skyseg-edge"]
    return build_parser().parse_args(test[2:])


def test_every_uav_has_a_health_check_and_the_leader_starts_once_its_followers_are_healthy():
    import yaml

    services = yaml.safe_load(COMPOSE.read_text())["services"]
    for name in ("leader", "follower-1", "follower-2", "follower-3"):
        args = healthcheck_args(services[name])
        assert (args.command, args.deploy_action, args.endpoint) == ("deploy", "health", None)
        assert services[name]["depends_on"]["router"] == {"condition": "service_started"}
    assert {name: dep["condition"] for name, dep in services["leader"]["depends_on"].items()} == {
        "router": "service_started", "follower-1": "service_healthy", "follower-2": "service_healthy",
        "follower-3": "service_healthy"}


def test_the_offline_override_runs_the_router_stand_in_from_the_local_image_and_starts_on_its_health(compose):
    import yaml

    override = yaml.safe_load((ROOT / "deploy" / "docker-compose.offline.yml").read_text())["services"]
    assert set(override) == {service.name for service in compose.services}
    for name, body in override.items():
        assert (body["image"], body["pull_policy"]) == ("skyseg-edge:0.1.0", "never")
        if name != "router":
            assert body["depends_on"]["router"] == {"condition": "service_healthy"}
    router = build_parser().parse_args(override["router"]["command"])
    assert router.command == "router" and router.config == "/etc/skyseg/zenoh/router.json5"
    args = healthcheck_args(override["router"])
    router_address = compose.service("router").address
    assert args.endpoint == [f"tcp/{router_address}:{ZENOH_PORT}"]
    assert set(override["leader"]["depends_on"]) == {"router", "follower-1", "follower-2", "follower-3"}


def test_deploy_image_takes_offline_and_refuses_a_context_without_a_dockerfile(tmp_path):
    from skyseg_edge import image

    args = build_parser().parse_args(["deploy", "image", "--offline", "--engine", "podman"])
    assert (args.deploy_action, args.offline, args.engine, args.tag) == ("image", True, "podman", "skyseg-edge:0.1.0")
    with pytest.raises(image.ImageError, match="no Dockerfile"):
        image.build(tmp_path, offline=True)
    with pytest.raises(image.ImageError, match="not installed"):
        image.find_engine("no-such-engine-here")


# -- the compose reader's errors ------------------------------------------------------------

NETWORK = """
networks:
  net:
    ipam:
      config:
        - subnet: 10.1.0.0/24
"""
LEADER = """
  leader:
    image: skyseg-edge:0.1.0
    command: ["leader", "--frames", "2"]
    networks: {net: {ipv4_address: 10.1.0.11}}
"""


def write_compose(tmp_path: Path, services: str, tail: str = NETWORK) -> Path:
    path = tmp_path / "compose.yml"
    path.write_text("services:" + services + tail)
    return path


@pytest.mark.parametrize("change, message", [
    (("", "    ports: ['7447:7447']\n"), "service leader: key 'ports' is not supported"),
    (("image: skyseg-edge:0.1.0", "image: ubuntu"), "image 'ubuntu' is neither skyseg-edge nor eclipse/zenoh"),
    (('"2"]', '"2", "--out", "${OUT}"]'), "variable interpolation is not supported"),
    (("", "    volumes: ['results:/results']\n"), "volume 'results' is not declared"),
    (("", "    volumes: ['./x']\n"), "is not SOURCE:TARGET"),
    (("", "    depends_on: [router]\n"), "depends on 'router', which is not a service"),
    (("", "    environment: {FLAG: true}\n"), "FLAG: value must be a string or a number"),
    (("{net: {ipv4_address: 10.1.0.11}}", "[net]"), "needs networks: {net: {ipv4_address: ...}}"),
])
def test_reader_errors_name_the_file_the_service_and_the_problem(tmp_path, change, message):
    old, new = change
    services = LEADER.replace(old, new) if old else LEADER + new
    path = write_compose(tmp_path, services)
    with pytest.raises(ComposeError) as error:
        read_compose(path)
    assert str(path) in str(error.value) and message in str(error.value)


def test_reader_rejects_addresses_outside_the_subnet_and_duplicates(tmp_path):
    with pytest.raises(ComposeError, match="10.2.0.11 is not a host address of 10.1.0.0/24"):
        read_compose(write_compose(tmp_path, LEADER.replace("10.1.0.11", "10.2.0.11")))
    twice = LEADER + LEADER.replace("leader:", "other:")
    with pytest.raises(ComposeError, match="ipv4_address 10.1.0.11 is also leader's"):
        read_compose(write_compose(tmp_path, twice))


def test_reader_rejects_dependency_cycles_and_missing_networks(tmp_path):
    cycle = (LEADER + "    depends_on: [other]\n"
             + LEADER.replace("leader:", "other:").replace(".11", ".12") + "    depends_on: [leader]\n")
    with pytest.raises(ComposeError, match="depends_on forms a cycle"):
        read_compose(write_compose(tmp_path, cycle))
    with pytest.raises(ComposeError, match="needs ipam.config"):
        read_compose(write_compose(tmp_path, LEADER, "networks:\n  net: {}\n"))


def test_reader_takes_string_commands_env_lists_env_files_and_start_order(tmp_path, monkeypatch):
    (tmp_path / "node.env").write_text("# comment\nA=from-file\nB='quoted value'\n")
    monkeypatch.setenv("PASSED", "through")
    services = """
  leader:
    image: registry:5000/skyseg-edge
    command: leader --frames 2 --out '/results/a b'
    env_file: node.env
    environment: ["A=from-environment", "PASSED", "UNSET_HERE"]
    depends_on: {zenohd: {condition: service_started}}
    volumes: ["./conf:/etc/conf:ro", "results:/results"]
    networks: {net: {ipv4_address: 10.1.0.11}}
  zenohd:
    image: eclipse/zenoh
    networks: {net: {ipv4_address: 10.1.0.10}}
"""
    compose = read_compose(write_compose(tmp_path, services, NETWORK + "volumes:\n  results:\n"))
    assert compose.names == ("zenohd", "leader")
    leader = compose.service("leader")
    assert leader.command == ("leader", "--frames", "2", "--out", "/results/a b")
    assert dict(leader.environment) == {"A": "from-environment", "B": "quoted value", "PASSED": "through"}
    assert compose.service("zenohd").is_router and compose.service("zenohd").tag == "latest"
    volumes = tmp_path / "run" / "volumes"
    assert host_value("/results/a b/x.json", leader, volumes) == str(volumes / "results" / "a b" / "x.json")
    assert host_value("/etc/conf/peer.json5", leader, volumes) == str(tmp_path / "conf" / "peer.json5")
    assert host_value("/results2/x", leader, volumes) == "/results2/x"
    assert host_value("tcp/10.1.0.11:7447", leader, volumes) == "tcp/10.1.0.11:7447"


def test_split_image():
    assert split_image("eclipse/zenoh:1.10.2") == ("eclipse/zenoh", "1.10.2")
    assert split_image("host:5000/skyseg-edge") == ("host:5000/skyseg-edge", "latest")
    assert split_image("host:5000/skyseg-edge:0.1") == ("host:5000/skyseg-edge", "0.1")


# -- planning ---------------------------------------------------------------------------------


def test_plan_maps_paths_appends_extra_args_and_drops_the_callers_skyseg_settings(compose, tmp_path, monkeypatch):
    monkeypatch.setenv("SKYSEG_ZENOH_MODE", "client")
    extra = ["leader=--frames 2", "follower-*=--follower-weights /w/f.pt", "leader=--no-pictures"]
    shape = ["follower-*=10mbit", "follower-2=24mbit"]
    plans = {plan.member.service: plan
             for plan in runner.plan_services(compose, tmp_path, build_parser(), extra_args=extra, shape=shape)}
    leader = plans["leader"]
    assert leader.argv[1:4] == ("-m", "skyseg_edge", "leader")
    assert leader.argv[-3:] == ("--frames", "2", "--no-pictures")
    assert str(tmp_path / "volumes" / "results" / "mission") in leader.argv
    assert leader.report == str(tmp_path / "volumes" / "results" / "mission" / "leader.json")
    assert leader.environment["SKYSEG_ZENOH_CONFIG"] == str(ROOT / "deploy" / "zenoh" / "peer.json5")
    assert "SKYSEG_ZENOH_MODE" not in leader.environment and leader.environment["PYTHONUNBUFFERED"] == "1"
    assert plans["follower-3"].argv[-2:] == ("--follower-weights", "/w/f.pt")
    assert plans["follower-3"].report == str(tmp_path / "volumes" / "results" / "mission" / "follower-3.json")
    assert plans["router"].argv[1:4] == ("-m", "skyseg_edge", "router") and plans["router"].report is None
    assert plans["router"].argv[-1] == str(ROOT / "deploy" / "zenoh" / "router.json5")
    assert plans["follower-2"].member.rate_bit_s == 24_000_000 and plans["follower-1"].member.rate_bit_s == 10_000_000
    assert plans["leader"].member.rate_bit_s is None
    assert plans["follower-1"].member.address == "10.77.0.21/24"


def test_plan_rejects_bad_extra_args_patterns_and_rates(compose, tmp_path):
    rejected = r"service leader: command .* is rejected: .*--frames: expected a positive"
    with pytest.raises(runner.DeployError, match=rejected):
        runner.plan_services(compose, tmp_path, build_parser(), extra_args=["leader=--frames many"])
    with pytest.raises(runner.DeployError, match="no service matches 'drone-\\*'"):
        runner.parse_assignments(["drone-*=--frames 2"], "--extra-args", compose)
    with pytest.raises(runner.DeployError, match="expected SERVICE=VALUE"):
        runner.parse_assignments(["--frames 2"], "--extra-args", compose)
    with pytest.raises(runner.DeployError, match="--shape leader=fast"):
        runner.plan_services(compose, tmp_path, build_parser(), shape=["leader=fast"])


# -- health check -------------------------------------------------------------------------------


def test_health_check_connects_to_each_fixed_tcp_endpoint():
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        assert health.check([f"tcp/127.0.0.1:{port}", "tcp/127.0.0.1:0", "udp/127.0.0.1:9"]) == []
    (problem,) = health.check([f"tcp/127.0.0.1:{port}"])
    assert problem.startswith(f"tcp/127.0.0.1:{port}: ")
    assert health.tcp_address("tcp/[::1]:7447#iface=lo") == ("::1", 7447)
    assert health.tcp_address("tls/10.77.0.21:7447") == ("10.77.0.21", 7447), "TLS listens on TCP"
    (problem,) = health.check([f"tls/127.0.0.1:{port}"])
    assert problem.startswith(f"tls/127.0.0.1:{port}: ")


def test_health_endpoints_come_from_the_variable_then_the_config_file(monkeypatch, tmp_path):
    for key in ("SKYSEG_ZENOH_LISTEN", "SKYSEG_ZENOH_CONFIG"):
        monkeypatch.delenv(key, raising=False)
    assert health.listen_endpoints() == []
    config = tmp_path / "peer.json5"
    config.write_text('{ listen: { endpoints: ["tcp/10.77.0.21:7447"] } }')
    monkeypatch.setenv("SKYSEG_ZENOH_CONFIG", str(config))
    assert health.listen_endpoints() == ["tcp/10.77.0.21:7447"]
    monkeypatch.setenv("SKYSEG_ZENOH_LISTEN", "tcp/10.77.0.22:7447")
    assert health.listen_endpoints() == ["tcp/10.77.0.22:7447"]


def test_health_command_exit_codes(capsys):
    with socket.create_server(("127.0.0.1", 0)) as server:
        endpoint = f"tcp/127.0.0.1:{server.getsockname()[1]}"
        args = build_parser().parse_args(["deploy", "health", "--endpoint", endpoint])
        assert args._run(args) == 0
    assert args._run(args) == 1
    assert "unhealthy: " + endpoint in capsys.readouterr().err


# -- traffic comparison ---------------------------------------------------------------------------


def test_traffic_compares_whole_links_with_the_reports(tmp_path):
    report = {"sent": {"by_link": {"follower-1->leader": {"payload_bytes": 1_000_000},
                                   "follower-1->follower-2": {"payload_bytes": 70_000}}},
              "received": {"by_link": {"leader->follower-1": {"payload_bytes": 300},
                                       "follower-2->follower-1": {"payload_bytes": 70_000}}}}
    (tmp_path / "f1.json").write_text(json.dumps(report))
    counters = {"follower-1": LinkCounters(rx_bytes=80_000, rx_packets=90, tx_bytes=1_080_000, tx_packets=100),
                "router": LinkCounters(rx_bytes=5_000, rx_packets=50, tx_bytes=4_000, tx_packets=40)}
    follower, router_link = traffic.compare(counters, {"follower-1": tmp_path / "f1.json", "router": None})
    assert (follower.payload_sent, follower.payload_received) == (1_070_000, 70_300)
    assert follower.carries_data and follower.overhead == pytest.approx(1_160_000 / 1_140_300 - 1)
    assert not router_link.carries_data and router_link.overhead is None
    table = traffic.format_traffic([follower, router_link])
    assert "| follower-1 | 1,080,000 | 1,070,000 | 80,000 | 70,300 | +1.73% |" in table
    assert "| router (no report) | 4,000 | - | 5,000 | - | - |" in table
    assert json.loads(json.dumps(follower.to_json()))["kernel_bytes"] == 1_160_000


def test_runner_actions_parse():
    parser = build_parser()
    up = parser.parse_args(["deploy", "netns", "up", "-d", "--shape", "follower-*=24mbit",
                            "--extra-args", "leader=--frames 2"])
    assert (up.netns_action, up.detach, up.shape, up.extra_args) == ("up", True, ["follower-*=24mbit"],
                                                                     ["leader=--frames 2"])
    down = parser.parse_args(["deploy", "netns", "down", "--run-dir", "x"])
    assert (down.netns_action, down.run_dir) == ("down", "x")


def test_dockerfile_user_health_timing_default_command_and_checkpoint_check():
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "useradd --system --uid 10001 --create-home skyseg" in dockerfile
    assert "mkdir /results && chown skyseg /results" in dockerfile
    assert re.search(r"^HEALTHCHECK --interval=30s .*--start-period=60s", dockerfile, re.M)
    assert re.search(r'^CMD \["--help"\]$', dockerfile, re.M)
    assert "shipped checkpoints missing" in dockerfile and "(w['leader'], w['follower'])" in dockerfile


def test_the_compose_leader_waits_120_s_for_its_followers_and_flies_20_frames(compose, tmp_path):
    args = parsed_command(compose.service("leader"), tmp_path)
    assert (args.wait_s, args.frames, args.followers) == (120.0, 20, 3)


def test_every_uav_reads_the_one_mission_file_and_states_no_mission_option_itself(compose, tmp_path):
    mission = str(Path(__file__).resolve().parents[1] / "deploy" / "mission.toml")
    for service in node_services(compose):
        args = parsed_command(service, tmp_path)
        assert args.config == mission, service.name
        assert (args.followers, args.dataset, args.corruption) == (3, "synthetic", "clean"), service.name
        assert not {"--followers", "--dataset", "--corruption", "--grid"} & set(service.command), service.name
