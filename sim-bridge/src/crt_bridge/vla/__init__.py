"""The policy side of the pipeline: the VLA node (``crt-vla``), the frame -> policy feature mapping,
a small pixel policy of ours behind LeRobot's policy interface, and the closed-loop evaluation
(``crt-eval``) that reproduces the paper's Table I on this bus."""
