# For a container engine without registry access (an air-gapped ground station, podman with no
# registry configured): the router is the project's Zenoh router stand-in (`skyseg-edge router`,
# the same Zenoh release as zenohd) in the node image, and every image is the locally built one.
#
#   skyseg-edge deploy image --offline
#   podman-compose -f deploy/docker-compose.yml -f deploy/docker-compose.offline.yml up --exit-code-from leader
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.offline.yml up --exit-code-from leader
#
# Build the image first: `up` would otherwise try the Dockerfile's online defaults.

x-local: &local
  image: skyseg-edge:0.1.0
  pull_policy: never

x-router-first: &router-first
  router:
    condition: service_healthy

services:
  router:
    <<: *local
    command: ["router", "--config", "/etc/skyseg/zenoh/router.json5"]
    healthcheck:
      test: ["CMD", "skyseg-edge", "deploy", "health", "--endpoint", "tcp/10.77.0.10:7447"]
      interval: 10s
      timeout: 30s
      retries: 3
      start_period: 30s

  leader:
    <<: *local
    depends_on:
      <<: *router-first
      follower-1:
        condition: service_healthy
      follower-2:
        condition: service_healthy
      follower-3:
        condition: service_healthy

  follower-1:
    <<: *local
    depends_on: *router-first

  follower-2:
    <<: *local
    depends_on: *router-first

  follower-3:
    <<: *local
    depends_on: *router-first
