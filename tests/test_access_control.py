"""The access table and the Zenoh `access_control` section generated from it (no processes;
tests/test_security.py flies a swarm under it)."""

from __future__ import annotations

import json

import pytest

from skyseg_edge.certs import identity_files
from skyseg_edge.transport import ZenohSettings
from skyseg_edge.transport.access import ACCESS_TABLE, PUT, SUBSCRIBE, TOKEN, Grant, access_control, node_keys
from skyseg_edge.transport.keys import FOLLOWER, LEADER


def allowed(section: dict, subject: str, flow: str, message: str) -> list[str]:
    """The key expressions on which `subject`'s policy allows `message` in `flow`."""
    rules = {rule["id"]: rule for rule in section["rules"]}
    policy = next(p for p in section["policies"] if p["subjects"] == [subject])
    found = []
    for rule_id in policy["rules"]:
        rule = rules[rule_id]
        if flow in rule["flows"] and message in rule["messages"]:
            found += rule["key_exprs"]
    return sorted(found)


def test_follower_n_may_put_only_its_result_and_its_bn_statistics_and_declare_only_its_token():
    section = access_control("skyseg", 3)
    assert allowed(section, "follower-2", "ingress", "put") == ["skyseg/bnstats/*/2", "skyseg/result/2"]
    assert allowed(section, "follower-2", "ingress", "liveliness_token") == ["skyseg/alive/follower/2"]
    assert allowed(section, "follower-2", "ingress", "declare_subscriber") == [
        "skyseg/bnaggregate/2", "skyseg/bncall/2", "skyseg/bnstats/2/*", "skyseg/patch/2"]
    assert allowed(section, "follower-2", "egress", "put") == [
        "skyseg/bnaggregate/2", "skyseg/bncall/2", "skyseg/bnstats/2/*", "skyseg/patch/2"]
    assert allowed(section, "follower-2", "ingress", "delete") == []


def test_only_the_leader_puts_patch_requests_and_it_alone_reads_results():
    section = access_control("skyseg", 3)
    assert allowed(section, "leader", "ingress", "put") == ["skyseg/bnaggregate/*", "skyseg/bncall/*", "skyseg/patch/*"]
    assert allowed(section, "leader", "egress", "put") == ["skyseg/bnstats/0/*", "skyseg/result/*"]
    for i in (1, 2, 3):
        assert not any("patch" in key for key in allowed(section, f"follower-{i}", "ingress", "put"))


def test_in_the_star_only_the_leader_puts_aggregates_and_calls_and_each_follower_hears_its_own():
    section = access_control("skyseg", 3)
    for kind in ("bnaggregate", "bncall"):
        for i in (1, 2, 3):
            assert not any(kind in key for key in allowed(section, f"follower-{i}", "ingress", "put"))
            assert f"skyseg/{kind}/*" not in allowed(section, f"follower-{i}", "ingress", "declare_subscriber")
        assert not any(kind in key for key in allowed(section, "replayer", "ingress", "put"))


def test_the_section_denies_by_default_and_names_each_member_by_its_certificate():
    section = access_control("skyseg", 2)
    assert section["enabled"] is True and section["default_permission"] == "deny"
    assert [s["cert_common_names"] for s in section["subjects"]] == [["leader"], ["follower-1"], ["follower-2"],
                                                                     ["replayer"], ["router"]]


def test_a_router_may_relay_what_any_row_grants_and_nothing_else():
    section = access_control("skyseg", 2)
    assert allowed(section, "router", "ingress", "put") == sorted(
        ["skyseg/patch/*", "skyseg/bnaggregate/*", "skyseg/bncall/*", "skyseg/result/1", "skyseg/bnstats/*/1", "skyseg/result/2",
         "skyseg/bnstats/*/2", "skyseg/result/*", "skyseg/bnstats/*/*"])  # the last two: the replayer's
    assert allowed(section, "router", "ingress", "delete") == []


def test_the_replayer_may_replay_followers_but_never_speak_for_the_leader():
    section = access_control("skyseg", 3)
    assert allowed(section, "replayer", "ingress", "put") == ["skyseg/bnstats/*/*", "skyseg/result/*"]
    assert allowed(section, "replayer", "ingress", "liveliness_token") == ["skyseg/alive/follower/*"]
    assert allowed(section, "replayer", "ingress", "declare_subscriber") == ["skyseg/patch/*"]
    assert allowed(section, "replayer", "egress", "put") == ["skyseg/patch/*"]
    for message in ("query", "reply", "declare_queryable", "liveliness_query", "delete"):
        assert allowed(section, "replayer", "ingress", message) == [], message
    assert "skyseg/result/*" in allowed(section, "router", "ingress", "put"), "the router relays the replayer too"


def test_a_new_message_kind_is_one_more_row():
    table = (*ACCESS_TABLE, Grant("report", FOLLOWER, PUT, ("{swarm}/report/{id}",)),
             Grant("report", LEADER, SUBSCRIBE, ("{swarm}/report/*",)))
    section = access_control("skyseg", 2, table)
    assert "skyseg/report/2" in allowed(section, "follower-2", "ingress", "put")
    assert "skyseg/report/*" in allowed(section, "leader", "ingress", "declare_subscriber")
    assert node_keys("skyseg", FOLLOWER, 1, TOKEN) == ["skyseg/alive/follower/1"]


def test_a_bad_row_or_swarm_is_refused():
    with pytest.raises(ValueError, match="unknown action"):
        access_control("skyseg", 2, (Grant("x", LEADER, "publish", ("{swarm}/x",)),))
    with pytest.raises(ValueError, match="unknown role"):
        access_control("skyseg", 2, (Grant("x", "ground-station", PUT, ("{swarm}/x",)),))
    with pytest.raises(ValueError, match="must not contain"):
        access_control("sky/seg", 2)


def test_zenoh_takes_the_section_with_tls_and_it_needs_tls(tmp_path):
    section = access_control("skyseg", 1)
    config = ZenohSettings(tls=identity_files(tmp_path, "leader"), access_control=section).to_zenoh_config()
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    assert len(json.loads(config.get_json("access_control/rules"))) == len(section["rules"])
    with pytest.raises(ValueError, match="needs mutual TLS"):
        ZenohSettings(access_control=section)


def test_a_query_row_lets_only_the_replying_role_answer(tmp_path):
    """A membership query as two new rows (the leader replies, followers ask), with real
    sessions: follower 2 gets the leader's answer and not the one follower 3's certificate
    forges from a session that enforces nothing itself (without follower 2's access list, both
    arrive: all replies are kept, none consolidated away)."""
    import time

    import zenoh

    from skyseg_edge.certs import issue_swarm
    from skyseg_edge.transport import free_loopback_ports, loopback_endpoint
    from skyseg_edge.transport.access import QUERY, REPLY

    issue_swarm(tmp_path, swarm="skyseg", followers=3)
    table = (*ACCESS_TABLE, Grant("members", LEADER, REPLY, ("{swarm}/members",)),
             Grant("members", FOLLOWER, QUERY, ("{swarm}/members",)))
    section = access_control("skyseg", 3, table)
    endpoint, forger = (loopback_endpoint(port, "tls") for port in free_loopback_ports(2))

    def session(node: str, enforcing: bool, **endpoints) -> zenoh.Session:
        return zenoh.open(ZenohSettings(tls=identity_files(tmp_path, node), access_control=section if enforcing else None,
                                        **endpoints).to_zenoh_config())

    sessions = [session("leader", True, listen=(endpoint,))]
    try:
        sessions.append(session("follower-3", False, connect=(endpoint,), listen=(forger,)))
        sessions.append(session("follower-2", True, connect=(endpoint, forger), listen=(loopback_endpoint(0, "tls"),)))
        leader, follower_3, follower_2 = sessions
        queryables = [leader.declare_queryable("skyseg/members", lambda q: q.reply("skyseg/members", b"leader")),
                      follower_3.declare_queryable("skyseg/members", lambda q: q.reply("skyseg/members", b"forged"))]
        time.sleep(2)
        replies = follower_2.get("skyseg/members", timeout=2, consolidation=zenoh.ConsolidationMode.NONE)
        answers = sorted(reply.ok.payload.to_bytes() for reply in replies if reply.ok)
        assert answers == [b"leader"]
        assert [r for r in follower_2.get("skyseg/result/*", timeout=1) if r.ok] == []
        for queryable in queryables:
            queryable.undeclare()
    finally:
        for opened in reversed(sessions):
            opened.close()


def test_a_session_with_the_replayers_certificate_gets_through_only_what_it_was_granted(tmp_path):
    """Real sessions: a session with the replayer's certificate that enforces nothing itself
    puts a result and a patch request and declares a follower's and the leader's tokens; the
    leader (with the access list) gets the result and the follower's token only."""
    import time

    import zenoh

    from skyseg_edge.certs import issue_swarm
    from skyseg_edge.transport import free_loopback_ports, loopback_endpoint

    issue_swarm(tmp_path, swarm="skyseg", followers=2)
    endpoint = loopback_endpoint(free_loopback_ports(1)[0], "tls")
    leader = zenoh.open(ZenohSettings(listen=(endpoint,), tls=identity_files(tmp_path, "leader"),
                                      access_control=access_control("skyseg", 2)).to_zenoh_config())
    try:
        got, tokens = [], []
        subscribers = [leader.declare_subscriber(key, lambda s: got.append(str(s.key_expr)))
                       for key in ("skyseg/patch/*", "skyseg/result/*")]
        subscribers.append(leader.liveliness().declare_subscriber("skyseg/alive/*/*",
                                                                  lambda s: tokens.append(str(s.key_expr))))
        replayer = zenoh.open(ZenohSettings(connect=(endpoint,), tls=identity_files(tmp_path, "replayer"))
                              .to_zenoh_config())
        try:
            declared = [replayer.liveliness().declare_token(key)
                        for key in ("skyseg/alive/follower/1", "skyseg/alive/leader/0")]
            time.sleep(1)
            for _ in range(10):
                replayer.put("skyseg/result/2", b"x")
                replayer.put("skyseg/patch/1", b"x")
                time.sleep(0.05)
            time.sleep(1)
            for token in declared:
                token.undeclare()
        finally:
            replayer.close()
    finally:
        leader.close()
    assert "skyseg/result/2" in got, "nothing got through: the test proves nothing"
    assert "skyseg/patch/1" not in got
    assert "skyseg/alive/follower/1" in tokens and "skyseg/alive/leader/0" not in tokens
