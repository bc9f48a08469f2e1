"""Zenoh settings and their precedence, key expressions, byte counters, signal handling."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from skyseg_edge.transport import (
    ByteCounters,
    ZenohSettings,
    free_loopback_ports,
    keys,
    loopback_endpoint,
    stop_on_signals,
)
from skyseg_edge.transport.counters import RECEIVED, SENT


def config_json(settings: ZenohSettings) -> dict:
    return json.loads(str(settings.to_zenoh_config()))


# -- settings --------------------------------------------------------------------------------


def test_defaults_are_a_loopback_peer_with_gossip_and_no_multicast_or_shared_memory():
    config = config_json(ZenohSettings())
    assert config["mode"] == "peer"
    assert config["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert config["connect"]["endpoints"] == []
    assert config["scouting"]["multicast"]["enabled"] is False
    assert config["scouting"]["gossip"]["enabled"] is True
    assert config["transport"]["shared_memory"]["enabled"] is False


def test_explicit_endpoints_reach_the_config():
    settings = ZenohSettings(listen=[loopback_endpoint(7447)], connect=[loopback_endpoint(7448)])
    config = config_json(settings)
    assert config["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert config["connect"]["endpoints"] == ["tcp/127.0.0.1:7448"]


def test_environment_overrides_the_base_settings():
    environ = {
        "SKYSEG_ZENOH_MODE": "client",
        "SKYSEG_ZENOH_LISTEN": "",  # empty counts as unset
        "SKYSEG_ZENOH_CONNECT": "tcp/127.0.0.1:7447, tcp/127.0.0.1:7448",
    }
    base = ZenohSettings(mode="peer", listen=["tcp/127.0.0.1:9000"], connect=["tcp/127.0.0.1:9001"])
    settings = ZenohSettings.from_env(base, environ=environ)
    assert settings.mode == "client"
    assert settings.listen == ("tcp/127.0.0.1:9000",)
    assert settings.connect == ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448")
    assert config_json(settings)["mode"] == "client"


def test_precedence_is_defaults_then_file_then_environment_then_command_line(tmp_path):
    config_file = tmp_path / "zenoh.json5"
    config_file.write_text(
        """{
          // a deployment file: client of a router, gossip off, multicast on
          mode: "client",
          connect: { endpoints: ["tcp/127.0.0.1:7000"] },
          listen: { endpoints: ["tcp/127.0.0.1:7001"] },
          scouting: { multicast: { enabled: true }, gossip: { enabled: false } },
        }"""
    )
    from_file = config_json(ZenohSettings(config_file=str(config_file)))
    assert from_file["mode"] == "client"
    assert from_file["listen"]["endpoints"] == ["tcp/127.0.0.1:7001"]
    assert from_file["connect"]["endpoints"] == ["tcp/127.0.0.1:7000"]
    assert from_file["scouting"]["gossip"]["enabled"] is False
    assert from_file["scouting"]["multicast"]["enabled"] is False  # forced off

    environ = {"SKYSEG_ZENOH_CONFIG": str(config_file), "SKYSEG_ZENOH_CONNECT": "tcp/127.0.0.1:7100"}
    from_env = ZenohSettings.from_env(environ=environ)
    assert config_json(from_env)["connect"]["endpoints"] == ["tcp/127.0.0.1:7100"]
    assert config_json(from_env)["mode"] == "client"

    from_cli = from_env.with_overrides(mode="peer", connect=["tcp/127.0.0.1:7200"])
    assert config_json(from_cli)["mode"] == "peer"
    assert config_json(from_cli)["connect"]["endpoints"] == ["tcp/127.0.0.1:7200"]
    assert config_json(from_cli)["listen"]["endpoints"] == ["tcp/127.0.0.1:7001"]


def test_multicast_and_shared_memory_follow_the_file_only_when_allowed(tmp_path):
    config_file = tmp_path / "zenoh.json5"
    config_file.write_text(
        "{ scouting: { multicast: { enabled: true } }, transport: { shared_memory: { enabled: true } } }"
    )
    forced = config_json(ZenohSettings(config_file=str(config_file)))
    assert forced["scouting"]["multicast"]["enabled"] is False
    assert forced["transport"]["shared_memory"]["enabled"] is False
    environ = {"SKYSEG_ZENOH_ALLOW_MULTICAST": "1", "SKYSEG_ZENOH_ALLOW_SHM": "1"}
    allowed = ZenohSettings.from_env(ZenohSettings(config_file=str(config_file)), environ=environ)
    assert allowed.allow_multicast and allowed.allow_shared_memory
    assert config_json(allowed)["scouting"]["multicast"]["enabled"] is True
    assert config_json(allowed)["transport"]["shared_memory"]["enabled"] is True


def test_zenoh_config_is_the_fallback_of_skyseg_zenoh_config(tmp_path):
    ours, zenohs = tmp_path / "ours.json5", tmp_path / "zenohs.json5"
    ours.write_text('{ mode: "client" }')
    zenohs.write_text('{ mode: "router" }')
    fallback = ZenohSettings.from_env(environ={"ZENOH_CONFIG": str(zenohs)})
    assert fallback.config_file == str(zenohs) and config_json(fallback)["mode"] == "router"
    both = ZenohSettings.from_env(environ={"ZENOH_CONFIG": str(zenohs), "SKYSEG_ZENOH_CONFIG": str(ours)})
    assert both.config_file == str(ours)
    empty = ZenohSettings.from_env(environ={"ZENOH_CONFIG": str(zenohs), "SKYSEG_ZENOH_CONFIG": " "})
    assert empty.config_file == str(zenohs)
    assert ZenohSettings.from_env(environ={}).config_file is None


def test_a_file_setting_the_project_turns_off_is_named_in_a_warning(tmp_path):
    on, off = tmp_path / "on.json5", tmp_path / "off.json5"
    on.write_text("{ scouting: { multicast: { enabled: true } } }")  # shared memory: Zenoh's default, on
    off.write_text("{ scouting: { multicast: { enabled: false } }, transport: { shared_memory: { enabled: false } } }")
    warnings = ZenohSettings(config_file=str(on)).overridden_file_settings()
    assert len(warnings) == 2
    assert "multicast scouting" in warnings[0] and "SKYSEG_ZENOH_ALLOW_MULTICAST=1" in warnings[0]
    assert "shared memory" in warnings[1] and "SKYSEG_ZENOH_ALLOW_SHM=1" in warnings[1]
    assert all(str(on) in warning for warning in warnings)
    assert ZenohSettings(config_file=str(off)).overridden_file_settings() == []
    assert ZenohSettings().overridden_file_settings() == []  # no file: nothing of the user's to override
    allowed = ZenohSettings(config_file=str(on), allow_multicast=True, allow_shared_memory=True)
    assert allowed.overridden_file_settings() == []


def test_a_session_logs_the_warning_and_zenohs_own_log_follows_rust_log(tmp_path):
    config_file = tmp_path / "on.json5"
    config_file.write_text("{ scouting: { multicast: { enabled: true } } }")
    script = (
        "from skyseg_edge.transport.config import ZenohSettings\n"
        "from skyseg_edge.transport.session import _open_session\n"
        f"_open_session(ZenohSettings(config_file={str(config_file)!r})).close()\n"
    )
    environ = {k: v for k, v in os.environ.items() if k != "RUST_LOG"}
    quiet = subprocess.run([sys.executable, "-c", script], env=environ, capture_output=True, text=True, timeout=60)
    assert quiet.returncode == 0, quiet.stderr
    assert "leaves multicast scouting on" in quiet.stderr
    assert "zenoh::" not in quiet.stdout + quiet.stderr
    logged = subprocess.run([sys.executable, "-c", script], env={**environ, "RUST_LOG": "info"},
                            capture_output=True, text=True, timeout=60)
    assert logged.returncode == 0, logged.stderr
    assert "zenoh::net::runtime" in logged.stdout and "INFO" in logged.stdout  # Zenoh logs on stdout


def test_invalid_settings_are_rejected_with_the_reason(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        ZenohSettings.from_env(environ={"SKYSEG_ZENOH_MODE": "satellite"})
    with pytest.raises(ValueError, match="not an endpoint"):
        ZenohSettings(listen=["127.0.0.1:7447"])
    with pytest.raises(TypeError, match="sequence"):
        ZenohSettings(connect="tcp/127.0.0.1:7447")
    with pytest.raises(ValueError, match="cannot read Zenoh config file"):
        ZenohSettings(config_file=str(tmp_path / "missing.json5")).to_zenoh_config()


def test_free_loopback_ports_are_distinct():
    ports = free_loopback_ports(4)
    assert len(set(ports)) == 4 and all(1024 <= port < 65536 for port in ports)


# -- keys ------------------------------------------------------------------------------------


def test_keys_follow_the_design_and_parse_back():
    assert keys.patch_key("skyseg", 2) == "skyseg/patch/2"
    assert keys.result_key("skyseg", 2) == "skyseg/result/2"
    assert keys.bnstats_key("skyseg", 1, 3) == "skyseg/bnstats/1/3"
    assert keys.alive_key("skyseg", "follower", 3) == "skyseg/alive/follower/3"
    assert keys.parse_key("skyseg/bnstats/1/3") == ("skyseg", "bnstats", (1, 3), None)
    assert keys.parse_key("skyseg/alive/leader/0") == ("skyseg", "alive", (0,), "leader")
    assert keys.parse_key(keys.result_key("uav-swarm_2", 12)).ids == (12,)


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$swarm", "a#b", "a?b", " skyseg"])
def test_swarm_names_that_would_change_a_key_are_rejected(swarm):
    with pytest.raises(ValueError):
        keys.validate_swarm(swarm)


@pytest.mark.parametrize(
    "key",
    ["skyseg", "skyseg/patch", "skyseg/patch/x", "skyseg/patch/01", "skyseg/patch/-1", "skyseg/patch/1/2",
     "skyseg/bnstats/1", "skyseg/telemetry/1", "skyseg/alive/pilot/1", "a*/result/1"],
)  # fmt: skip
def test_keys_outside_the_design_do_not_parse(key):
    with pytest.raises(ValueError):
        keys.parse_key(key)


def test_node_names():
    assert keys.node_name("leader", 0) == "leader"
    assert keys.node_name("follower", 2) == "follower-2"


# -- counters --------------------------------------------------------------------------------


def test_counters_split_by_type_link_and_frame_and_are_json_able():
    counters = ByteCounters()
    link = dict(sender="follower-2", receiver="leader")
    counters.record(SENT, "result", **link, frame_id=1, data_bytes=1_440_000, payload_bytes=1_440_368)
    counters.record(SENT, "result", **link, frame_id=2, data_bytes=1_440_000, payload_bytes=1_440_368)
    peer_link = dict(sender="follower-3", receiver="follower-2")
    counters.record(RECEIVED, "bnstats", **peer_link, frame_id=2, data_bytes=71_488, payload_bytes=71_800)
    counters.record_malformed("result")
    snapshot = json.loads(json.dumps(counters.snapshot()))
    assert snapshot["sent"]["by_type"] == {
        "result": {"messages": 2, "data_bytes": 2_880_000, "payload_bytes": 2_880_736}
    }
    assert snapshot["sent"]["by_link"]["follower-2->leader"]["messages"] == 2
    assert snapshot["sent"]["by_frame"]["2"]["result"]["data_bytes"] == 1_440_000
    assert snapshot["received"]["by_link"] == {
        "follower-3->follower-2": {"messages": 1, "data_bytes": 71_488, "payload_bytes": 71_800}
    }
    assert snapshot["malformed"] == {"result": 1} and snapshot["dropped"] == {}


def test_counters_are_exact_under_concurrent_updates():
    counters = ByteCounters()

    def count() -> None:
        for frame_id in range(1000):
            counters.record(
                SENT, "bnstats", sender="a", receiver="b", frame_id=frame_id, data_bytes=4, payload_bytes=5
            )

    threads = [threading.Thread(target=count) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(10)
    tally = counters.snapshot()["sent"]["by_type"]["bnstats"]
    assert tally == {"messages": 4000, "data_bytes": 16_000, "payload_bytes": 20_000}


# -- shutdown --------------------------------------------------------------------------------


def test_first_signal_sets_the_event_and_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_second_signal_interrupts():
    with pytest.raises(KeyboardInterrupt), stop_on_signals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.wait(5.0)
        os.kill(os.getpid(), signal.SIGINT)
        stop.wait(5.0)
