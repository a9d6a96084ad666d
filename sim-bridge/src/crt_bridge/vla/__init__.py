"""The policy side of the pipeline: the VLA node (``crt-vla``), the frame -> policy feature mapping,
the policy loader, the failover between restored and corrupted frames, and a small pixel policy of
ours behind LeRobot's policy interface with its data collection and training."""
