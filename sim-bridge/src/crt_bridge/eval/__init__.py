"""``crt-eval``: the closed-loop robustness evaluation, the paper's Table I measured on this bus."""
