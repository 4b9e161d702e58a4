# Two commands for a newcomer (see README):
#   make demo   set up what is missing, train ProtoSAC on Pendulum-v1 into recordings/demo, evaluate it,
#               then serve the dashboard on it (http://127.0.0.1:8080/, Ctrl-C stops)
#   make test   set up what is missing, run the whole test suite
# Setup is idempotent: the PyTorch venv lives in ~/.cache/protosac/torch-2.13.0 (or
# $PROTOSAC_VENV) and is created only when missing.

SHELL := /bin/bash
CARGO ?= cargo
DEMO_ENV ?= Pendulum-v1
DEMO_ALGO ?= protosac
DEMO_STEPS ?= 30000
DEMO_SEED ?= 0
DEMO_ADDR ?= 127.0.0.1:8080

.PHONY: setup setup-test setup-bench build demo test lint bench

setup:
	@scripts/setup-venv.sh >/dev/null

setup-test:
	@scripts/setup-venv.sh --test >/dev/null
	@scripts/setup-browser.sh
	@scripts/setup-cluster.sh

setup-bench:
	@scripts/setup-venv.sh --bench >/dev/null

build: setup
	$(CARGO) build --release

demo: build
	./target/release/protosac train --env $(DEMO_ENV) --algo $(DEMO_ALGO) --steps $(DEMO_STEPS) --seed $(DEMO_SEED) --out recordings/demo
	./target/release/protosac eval --model recordings/demo/agent.safetensors --episodes 30 --seed 0
	@echo "dashboard: http://$(DEMO_ADDR)/  (Ctrl-C stops the server)"
	./target/release/protosac serve --models recordings/demo --addr $(DEMO_ADDR)

test: setup-test
	$(CARGO) test --release --workspace

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --workspace --all-targets -- -D warnings

# Learning results and speed (not part of the tests). About 2 h on 2 cores. The benchmarks are
# their own binary, protosac-bench (crate bench/), which `build` builds with the workspace. The
# first line measures against Stable-Baselines3 SAC in the same run (setup-bench installs it);
# the last line is the paper's comparison (SAC, ProtoSAC, Shared-PW-Net; Tables 2, 3 and 5) on
# Pendulum-v1.
bench: build setup-bench
	./target/release/protosac-bench throughput --env Pendulum-v1 --algo sac,protosac --steps 2000 --whole sac=3000,protosac=8000 --repeats 3 --concurrent 2
	./target/release/protosac-bench serve
	./target/release/protosac-bench learn --env Pendulum-v1 --algo sac --seeds 0,1,2 --steps 20000 --episodes 30 --threshold -200
	./target/release/protosac-bench learn --env Pendulum-v1 --algo protosac --seeds 0,1,2 --steps 30000 --episodes 30 --threshold -200
	./target/release/protosac-bench learn --env MountainCarContinuous-v0 --algo sac --seeds 0 --steps 50000 --episodes 30 --threshold 90
	./target/release/protosac-bench learn --env MountainCarContinuous-v0 --algo protosac --seeds 0,1,2 --steps 50000 --episodes 30 --threshold 90
	./target/release/protosac-bench learn --env MountainCarContinuous-v0 --algo protosac --seeds 0,1,2 --steps 100000 --episodes 30 --threshold 90
	./target/release/protosac reproduce --env Pendulum-v1 --seeds 0,1 --record none --out recordings/reproduce-Pendulum-v1
