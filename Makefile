# faultgrid: `make demo` runs the main job, `make test` runs the tests. Both set up what they need.
.PHONY: setup setup-all demo test bench lint fmt clean-cache

CARGO ?= cargo

setup:
	@tools/setup.sh test

setup-all:
	@tools/setup.sh all

## The main job: a real rollout on the real LIBERO scenes (becomes the embedded sweep with the orchestrator).
demo: setup-all
	$(CARGO) build --release --bin faultgrid
	tools/demo.sh

## Lint, then every test (unit, integration, parity against LIBERO's own rollouts).
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) test --workspace

## Benchmarks (env step vs LIBERO's Python step vs bare mj_step; orchestrator grid).
bench:
	@tools/setup.sh bench
	$(CARGO) bench --workspace

fmt:
	$(CARGO) fmt --all
