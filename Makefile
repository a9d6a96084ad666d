# The project's entry points. `make setup` once on a fresh machine; `make run`; `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup protos build run test test-rust test-python lint fixtures gallery flake-check

setup:
	scripts/setup.sh

protos:
	scripts/gen-protos.sh $(PY)

build:
	cargo build --workspace --all-targets --locked

run: setup
	scripts/run-pipeline.sh

test: setup
	cargo test --workspace --locked
	$(VENV)/bin/pytest -q sim-bridge/tests tests
	$(VENV)/bin/pytest -q models/tests

# The suites many times (the fast ones 20) with every core kept busy; prints each test that failed
# at least once with its count.
# Not part of CI: run it on a change that touches timing. Options: scripts/flake-check.py --help.
flake-check: setup
	scripts/flake-check.py --contention $(FLAKE_ARGS)

lint:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --locked -- -D warnings
	$(VENV)/bin/ruff check sim-bridge tests models

# The tiny CRT generator that crt-node's tests load (seeded random init, dynamic N, H, W).
fixtures:
	OMP_WAIT_POLICY=PASSIVE $(VENV)/bin/crt-export --random-init --preset tiny --seed 0 --size 64 \
		--out services/crt-node/tests/fixtures/crt-tiny.onnx

# docs/gallery/: every corruption on a Meta-World and a LIBERO-10 frame (renders both; ~2 min).
gallery:
	VENV=$(VENV) scripts/make-gallery.sh
