"""The UAV processes: leader, follower, and the local swarm launcher. They only wire together
the pipeline step, the transport, the emulation and the records."""
