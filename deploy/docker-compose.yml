# A SkySeg swarm: a Zenoh router, the leader UAV and three follower UAVs, one container each.
#
#   docker compose -f deploy/docker-compose.yml up --build --exit-code-from leader
#
# flies one mission (20 frames) and stops when the leader is done; the results (frames.jsonl,
# summary.json, leader.json, follower-N.json, pictures) are in the `results` volume, under
# mission/. Without Docker, `skyseg-edge deploy netns up` runs this same file in network
# namespaces (docs/deployment.md).
#
# Addressing: fixed addresses on one bridge network. The router is the only address every UAV
# must know (deploy/zenoh/peer.json5 connects to it); each UAV listens on its own address
# (SKYSEG_ZENOH_LISTEN), which the router's gossip hands to the others, so data flows UAV to
# UAV. To move the swarm to another subnet, change the subnet and every ipv4_address here,
# each SKYSEG_ZENOH_LISTEN, and the router's address in deploy/zenoh/*.json5.
#
# Every mission option (--dataset, --corruption, --grid, ...) must be the same in the leader's
# and the followers' commands: they all read deploy/mission.toml (`--config`), where the mission
# is stated once; a service's own command line wins over the file.
#
# Mutual TLS on every link, each node held to its role's keys (docs/security.md). Issue the
# swarm's identities into deploy/certs first, every node's certificate naming its address:
#
#   skyseg-edge certs --followers 3 --out deploy/certs --host router=10.77.0.10 \
#       --host leader=10.77.0.11 --host follower-1=10.77.0.21 --host follower-2=10.77.0.22 \
#       --host follower-3=10.77.0.23
#
# They are mounted read-only at /etc/skyseg/certs; SKYSEG_ZENOH_SECURE tells each node (and the
# router stand-in; zenohd reads deploy/zenoh/router.json5) where its identity is.

name: skyseg

# Healthy while the node's Zenoh session accepts connections on its own address (the image's
# check, polled more often so that the leader starts soon after its followers; the check is a
# Python process, which takes seconds to start on a loaded board).
x-uav-health: &uav-health
  test: ["CMD", "skyseg-edge", "deploy", "health"]
  interval: 10s
  timeout: 30s
  retries: 3
  start_period: 60s

x-uav: &uav
  image: skyseg-edge:0.1.0
  build:
    context: ..
    dockerfile: Dockerfile
  # zenohd's image has no probe to run, so the UAVs wait for its start only.
  depends_on:
    router:
      condition: service_started
  healthcheck: *uav-health
  volumes:
    - ./zenoh:/etc/skyseg/zenoh:ro
    - ./certs:/etc/skyseg/certs:ro
    - ./mission.toml:/etc/skyseg/mission.toml:ro
    - results:/results

services:
  router:
    # The same Zenoh release as the eclipse-zenoh package the nodes use (pyproject.toml).
    image: eclipse/zenoh:1.10.2
    init: true
    command: ["--config", "/etc/skyseg/zenoh/router.json5"]
    environment:
      SKYSEG_ZENOH_SECURE: /etc/skyseg/certs
    volumes:
      - ./zenoh:/etc/skyseg/zenoh:ro
      - ./certs:/etc/skyseg/certs:ro
    networks:
      swarm:
        ipv4_address: 10.77.0.10

  leader:
    <<: *uav
    # The followers first: the leader starts its mission once they are up (it waits for their
    # liveliness tokens anyway, --wait-s).
    depends_on:
      router:
        condition: service_started
      follower-1:
        condition: service_healthy
      follower-2:
        condition: service_healthy
      follower-3:
        condition: service_healthy
    command: ["leader", "--config", "/etc/skyseg/mission.toml", "--out", "/results/mission", "--quiet"]
    environment:
      SKYSEG_ZENOH_CONFIG: /etc/skyseg/zenoh/peer.json5
      SKYSEG_ZENOH_LISTEN: tls/10.77.0.11:7447
      SKYSEG_ZENOH_SECURE: /etc/skyseg/certs
    networks:
      swarm:
        ipv4_address: 10.77.0.11

  follower-1:
    <<: *uav
    command: ["follower", "--config", "/etc/skyseg/mission.toml", "--id", "1", "--report",
              "/results/mission/follower-1.json"]
    environment:
      SKYSEG_ZENOH_CONFIG: /etc/skyseg/zenoh/peer.json5
      SKYSEG_ZENOH_LISTEN: tls/10.77.0.21:7447
      SKYSEG_ZENOH_SECURE: /etc/skyseg/certs
    networks:
      swarm:
        ipv4_address: 10.77.0.21

  follower-2:
    <<: *uav
    command: ["follower", "--config", "/etc/skyseg/mission.toml", "--id", "2", "--report",
              "/results/mission/follower-2.json"]
    environment:
      SKYSEG_ZENOH_CONFIG: /etc/skyseg/zenoh/peer.json5
      SKYSEG_ZENOH_LISTEN: tls/10.77.0.22:7447
      SKYSEG_ZENOH_SECURE: /etc/skyseg/certs
    networks:
      swarm:
        ipv4_address: 10.77.0.22

  follower-3:
    <<: *uav
    command: ["follower", "--config", "/etc/skyseg/mission.toml", "--id", "3", "--report",
              "/results/mission/follower-3.json"]
    environment:
      SKYSEG_ZENOH_CONFIG: /etc/skyseg/zenoh/peer.json5
      SKYSEG_ZENOH_LISTEN: tls/10.77.0.23:7447
      SKYSEG_ZENOH_SECURE: /etc/skyseg/certs
    networks:
      swarm:
        ipv4_address: 10.77.0.23

networks:
  swarm:
    driver: bridge
    ipam:
      config:
        - subnet: 10.77.0.0/24

volumes:
  results:
