# The project's entry points. `make setup` once on a fresh machine; `make run`; `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup protos build run test test-rust test-python lint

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

lint:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --locked -- -D warnings
	$(VENV)/bin/ruff check sim-bridge tests
