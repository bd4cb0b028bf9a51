"""Real-time runtime: the deadline loop, the side node, the link, the bridge, the launcher,
run registry and fidelity verdicts. One side (or the link) per process."""
