"""Access control by identity: who may put, subscribe, query, reply and declare liveliness on
which keys, as ONE table, and the Zenoh `access_control` section generated from it.

A secure node (`--secure`) knows every peer by the common name of its certificate (`leader`,
`follower-3`, `router`: `certs.py`), which mutual TLS has verified. Every node of a secure swarm
carries the same access list and enforces it on its own links: on what arrives from a peer
(`ingress`: that peer's row of the table) and on what it sends to a peer (`egress`: what that
peer's row lets it receive). Anything the table does not grant is denied.

The table (`ACCESS_TABLE`): one row per message kind and role. `{swarm}` is the swarm name,
`{id}` the node's own id, `{role}` its role; `*` a chunk of any node:

    message kind  role      action      key expressions
    patch         leader    put         {swarm}/patch/*            (requests go to any follower)
    patch         follower  subscribe   {swarm}/patch/{id}         (its own requests only)
    result        follower  put         {swarm}/result/{id}
    result        leader    subscribe   {swarm}/result/*
    bnstats       follower  put         {swarm}/bnstats/*/{id}     (to every peer or the leader, from itself)
    bnstats       follower  subscribe   {swarm}/bnstats/{id}/*     (to itself, from every peer)
    bnstats       leader    subscribe   {swarm}/bnstats/0/*        (star topology: from every follower)
    bnaggregate   leader    put         {swarm}/bnaggregate/*      (star topology: to any follower)
    bnaggregate   follower  subscribe   {swarm}/bnaggregate/{id}   (star topology: its own aggregates)
    bncall        leader    put         {swarm}/bncall/*           (star topology: calls to any follower)
    bncall        follower  subscribe   {swarm}/bncall/{id}        (star topology: its own calls)
    alive         any       token       {swarm}/alive/{role}/{id}  (its own liveliness token)
    alive         any       watch       {swarm}/alive/*/*          (everyone's tokens)
    alive         any       ask         {swarm}/alive/{role}/{id}  (who else holds its token: claim)
    members       leader    reply       {swarm}/members            (the followers whose tokens it holds)
    members       follower  query       {swarm}/members            (asked before it flies: claim)
    holder        any       reply       {swarm}/holder/{role}/{id} (when it announced itself)
    holder        any       query       {swarm}/holder/{role}/{id} (a newer holder of its id?)
    report        follower  reply       {swarm}/report/{id}        (its counters, at the mission's end)
    report        leader    query       {swarm}/report/*           (every follower's counters)
    result        replayer  put         {swarm}/result/*           (recorded results, any follower's)
    bnstats       replayer  put         {swarm}/bnstats/*/*        (recorded statistics, any pair's)
    alive         replayer  token       {swarm}/alive/follower/*   (the followers it stands in for)
    alive         replayer  watch       {swarm}/alive/*/*          (--pace answer: when the leader leaves)
    patch         replayer  subscribe   {swarm}/patch/*            (--pace answer: what the leader asks)

`any` is a member's role (leader, follower). The replayer (`skyseg-edge replay --secure`,
certificate `replayer`) is an identity of its own, granted what it needs to replay followers:
their results, their BN statistics and their tokens, and to hear the leader's requests it
answers. It may not put patch requests, declare the leader's token, or answer or ask any query:
a follower's recording (the requests it received) cannot be replayed into a secure swarm. Its
rows are in every node's list; they grant nothing where no `replayer` certificate was issued
(`skyseg-edge certs --no-replayer`).

A new message kind adds its rows here and nothing else: for a query, `query` for the asking
role and `reply` for the answering one.

What each action means on a link to the peer `P` (Zenoh's message names):

    action     P may send (ingress)                       P may be sent (egress)
    put        put on the key                             declare_subscriber on the key (whoever subscribes it)
    subscribe  declare_subscriber on the key              put on the key
    query      query on the key                           reply on the key, declare_queryable on the key
    reply      declare_queryable and reply on the key     query on the key
    token      liveliness_token on the key                -
    watch      declare_liveliness_subscriber on the key   liveliness_token on the key
    ask        liveliness_query on the key                liveliness_token on the key

A node's own declarations (its subscribers, queryables and liveliness subscribers, what it
asks) go to every member on any key of the swarm: telling a peer what this node listens to
grants the peer nothing. A router relays: it may send and receive whatever any row grants
(its own ingress already holds each node to its row).

Zenoh matches a rule to a message when the rule's key expression includes the message's
(`skyseg/result/*` includes `skyseg/result/2`; a subscription to `skyseg/**` is included in no
rule, so it is denied).
"""

from __future__ import annotations

import json
from typing import NamedTuple

from skyseg_edge.certs import REPLAYER, ROUTER
from skyseg_edge.transport import keys

PUT = "put"
SUBSCRIBE = "subscribe"
QUERY = "query"
REPLY = "reply"
TOKEN = "token"
WATCH = "watch"
ASK = "ask"
ACTIONS = (PUT, SUBSCRIBE, QUERY, REPLY, TOKEN, WATCH, ASK)
#: A row for every member's role (`keys.ROLES`: the leader and the followers, not the replayer).
ANY_ROLE = "any"

INGRESS = "ingress"
EGRESS = "egress"


class Grant(NamedTuple):
    """One row of the table: `role` may do `action` on `key_exprs` (templates, module docstring)
    for messages of `kind`."""

    kind: str
    role: str
    action: str
    key_exprs: tuple[str, ...]


ACCESS_TABLE: tuple[Grant, ...] = (
    Grant(keys.PATCH, keys.LEADER, PUT, ("{swarm}/patch/*",)),
    Grant(keys.PATCH, keys.FOLLOWER, SUBSCRIBE, ("{swarm}/patch/{id}",)),
    Grant(keys.RESULT, keys.FOLLOWER, PUT, ("{swarm}/result/{id}",)),
    Grant(keys.RESULT, keys.LEADER, SUBSCRIBE, ("{swarm}/result/*",)),
    Grant(keys.BNSTATS, keys.FOLLOWER, PUT, ("{swarm}/bnstats/*/{id}",)),
    Grant(keys.BNSTATS, keys.FOLLOWER, SUBSCRIBE, ("{swarm}/bnstats/{id}/*",)),
    Grant(keys.BNSTATS, keys.LEADER, SUBSCRIBE, ("{swarm}/bnstats/{id}/*",)),
    Grant(keys.BNAGGREGATE, keys.LEADER, PUT, ("{swarm}/bnaggregate/*",)),
    Grant(keys.BNAGGREGATE, keys.FOLLOWER, SUBSCRIBE, ("{swarm}/bnaggregate/{id}",)),
    Grant(keys.BNCALL, keys.LEADER, PUT, ("{swarm}/bncall/*",)),
    Grant(keys.BNCALL, keys.FOLLOWER, SUBSCRIBE, ("{swarm}/bncall/{id}",)),
    Grant(keys.ALIVE, ANY_ROLE, TOKEN, ("{swarm}/alive/{role}/{id}",)),
    Grant(keys.ALIVE, ANY_ROLE, WATCH, ("{swarm}/alive/*/*",)),
    Grant(keys.ALIVE, ANY_ROLE, ASK, ("{swarm}/alive/{role}/{id}",)),
    Grant(keys.MEMBERS, keys.LEADER, REPLY, ("{swarm}/members",)),
    Grant(keys.MEMBERS, keys.FOLLOWER, QUERY, ("{swarm}/members",)),
    Grant(keys.HOLDER, ANY_ROLE, REPLY, ("{swarm}/holder/{role}/{id}",)),
    Grant(keys.HOLDER, ANY_ROLE, QUERY, ("{swarm}/holder/{role}/{id}",)),
    Grant(keys.REPORT, keys.FOLLOWER, REPLY, ("{swarm}/report/{id}",)),
    Grant(keys.REPORT, keys.LEADER, QUERY, ("{swarm}/report/*",)),
    Grant(keys.RESULT, REPLAYER, PUT, ("{swarm}/result/*",)),
    Grant(keys.BNSTATS, REPLAYER, PUT, ("{swarm}/bnstats/*/*",)),
    Grant(keys.ALIVE, REPLAYER, TOKEN, ("{swarm}/alive/follower/*",)),
    Grant(keys.ALIVE, REPLAYER, WATCH, ("{swarm}/alive/*/*",)),
    Grant(keys.PATCH, REPLAYER, SUBSCRIBE, ("{swarm}/patch/*",)),
)

#: Zenoh's message names that an action of a peer's row allows, per flow (module docstring).
_MESSAGES: dict[str, dict[str, tuple[str, ...]]] = {
    PUT: {INGRESS: ("put",), EGRESS: ("declare_subscriber",)},
    SUBSCRIBE: {INGRESS: ("declare_subscriber",), EGRESS: ("put",)},
    QUERY: {INGRESS: ("query",), EGRESS: ("reply", "declare_queryable")},
    REPLY: {INGRESS: ("declare_queryable", "reply"), EGRESS: ("query",)},
    TOKEN: {INGRESS: ("liveliness_token",), EGRESS: ()},
    WATCH: {INGRESS: ("declare_liveliness_subscriber",), EGRESS: ("liveliness_token",)},
    ASK: {INGRESS: ("liveliness_query",), EGRESS: ("liveliness_token",)},
}
#: What a node declares itself, sent to every member on any key of the swarm.
_OWN_DECLARATIONS = ("declare_subscriber", "declare_queryable", "declare_liveliness_subscriber",
                     "liveliness_query")


def _check_table(table: tuple[Grant, ...]) -> None:
    for grant in table:
        if grant.action not in ACTIONS:
            raise ValueError(f"access table: unknown action {grant.action!r} (one of {ACTIONS})")
        if grant.role not in (*keys.ROLES, ANY_ROLE, REPLAYER):
            raise ValueError(f"access table: unknown role {grant.role!r}")


def node_keys(swarm: str, role: str, node_id: int, action: str,
              table: tuple[Grant, ...] = ACCESS_TABLE) -> list[str]:
    """The key expressions on which the node `role`/`node_id` (or the `REPLAYER`) may do `action`."""
    if role != REPLAYER:
        keys.node_name(role, node_id)  # validates both
    found = []
    for grant in table:
        if grant.action == action and (grant.role == role or (grant.role == ANY_ROLE and role in keys.ROLES)):
            found += [template.format(swarm=keys.validate_swarm(swarm), id=node_id, role=role)
                      for template in grant.key_exprs]
    return list(dict.fromkeys(found))


def _subjects(followers: int) -> list[tuple[str, str, int]]:
    """(certificate name, role, id) of every member of a swarm of `followers` followers, and
    of the replayer."""
    return [(keys.LEADER, keys.LEADER, keys.LEADER_ID),
            *((keys.node_name(keys.FOLLOWER, i), keys.FOLLOWER, i) for i in range(1, followers + 1)),
            (REPLAYER, REPLAYER, 0)]


def access_control(swarm: str, followers: int, table: tuple[Grant, ...] = ACCESS_TABLE) -> dict:
    """Zenoh's `access_control` section for a swarm of the leader and followers 1..`followers`
    (and a router and the replayer): enabled, deny by default, one subject per node by
    certificate common name, the table's rules for each (module docstring)."""
    _check_table(table)
    if isinstance(followers, bool) or not isinstance(followers, int) or followers < 0:
        raise ValueError(f"followers must be a non-negative integer, got {followers!r}")
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> str | None:
        if not messages or not key_exprs:
            return None
        rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                      "messages": sorted(set(messages)), "key_exprs": key_exprs})
        return rule_id

    def grants_of(role: str, node_id: int) -> dict[str, dict[str, list[str]]]:
        """Per flow, per Zenoh message name: the keys this node's row allows."""
        allowed: dict[str, dict[str, list[str]]] = {INGRESS: {}, EGRESS: {}}
        for action in ACTIONS:
            key_exprs = node_keys(swarm, role, node_id, action, table)
            for flow in (INGRESS, EGRESS):
                for message in _MESSAGES[action][flow]:
                    allowed[flow].setdefault(message, []).extend(key_exprs)
        return allowed

    everything: dict[str, dict[str, list[str]]] = {INGRESS: {}, EGRESS: {}}
    for name, role, node_id in _subjects(followers):
        allowed = grants_of(role, node_id)
        ids = []
        for flow in (INGRESS, EGRESS):
            # One rule per set of keys: Zenoh's rules name messages and keys together.
            by_keys: dict[tuple[str, ...], list[str]] = {}
            for message, key_exprs in allowed[flow].items():
                if key_exprs:
                    by_keys.setdefault(tuple(dict.fromkeys(key_exprs)), []).append(message)
                    everything[flow].setdefault(message, []).extend(key_exprs)
            for n, (key_exprs, messages) in enumerate(sorted(by_keys.items())):
                ids.append(rule(f"{name}-{flow}-{n}", flow, messages, list(key_exprs)))
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "subjects": [name],
                         "rules": [i for i in ids if i] + ["own-declarations"]})
    rule("own-declarations", EGRESS, list(_OWN_DECLARATIONS), [f"{swarm}/**"])
    router_rules = []
    for flow in (INGRESS, EGRESS):
        for message, key_exprs in sorted(everything[flow].items()):
            router_rules.append(rule(f"{ROUTER}-{flow}-{message}", flow, [message], list(dict.fromkeys(key_exprs))))
    subjects.append({"id": ROUTER, "cert_common_names": [ROUTER]})
    policies.append({"id": ROUTER, "subjects": [ROUTER], "rules": [i for i in router_rules if i] + ["own-declarations"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def json5_block(swarm: str, followers: int, indent: str = "  ") -> str:
    """`access_control` for a config file (deploy/zenoh/router.json5): one rule, subject or
    policy per line."""
    section = access_control(swarm, followers)
    lines = [f"{indent}access_control: {{", f"{indent}  enabled: true,", f'{indent}  default_permission: "deny",']
    for part in ("rules", "subjects", "policies"):
        lines.append(f"{indent}  {part}: [")
        lines += [f"{indent}    {json.dumps(item)}," for item in section[part]]
        lines.append(f"{indent}  ],")
    lines.append(f"{indent}}},")
    return "\n".join(lines)
