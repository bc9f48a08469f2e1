"""The docker-compose swarm run in network namespaces, without a container engine.

One module per concern: `compose` (reading docker-compose.yml), `network` (namespaces, veth
pairs, bridge, tbf, kernel counters), `processes` (starting and stopping service processes in
namespaces), `traffic` (kernel against node byte counters), `runner` (`up` / `down` and the run
folder; it starts `skyseg-edge router` for the zenohd service). docs/deployment.md describes the whole.
"""
