# faultgrid: `make demo` runs the main job, `make test` runs the tests. Both set up what they need.
.PHONY: setup setup-all pack demo test bench lint fmt clean-cache

CARGO ?= cargo

setup:
	@tools/setup.sh test

## The full scene pack: all 40 tasks of the four suites (exported in parallel, one per core).
setup-all:
	@tools/setup.sh all

## Export tasks into the scene pack: make pack TASKS=libero_goal/3,libero_10 (tasks or suites).
pack:
	@tools/setup.sh pack "$(TASKS)"

## The main job: a small real sweep on the real LIBERO scenes (tools/demo.sh). It exports only
## the demo's six tasks, beside the release build, and starts.
demo:
	@tools/setup.sh base
	@tools/setup.sh demo & export=$$!; \
	  $(CARGO) build --release --bin faultgrid || { kill $$export 2>/dev/null; exit 1; }; \
	  wait $$export
	tools/demo.sh

## Lint, then every test (unit, integration, parity against LIBERO's own rollouts).
test: setup
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) test --workspace
	.venv/bin/python -m pytest -q worker/env/exporter

## Benchmarks (env step vs LIBERO's Python step vs bare mj_step; orchestrator grid).
bench:
	@tools/setup.sh bench
	$(CARGO) bench --workspace

fmt:
	$(CARGO) fmt --all
