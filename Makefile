# faultgrid: `make demo` runs the main job, `make test` runs the tests. Both set up what they need.
.PHONY: setup setup-all pack bc demo test bench lint fmt clean-cache

CARGO ?= cargo

setup:
	@tools/setup.sh test

## The full scene pack: all 40 tasks of the four suites (exported in parallel, one per core).
setup-all:
	@tools/setup.sh pack libero_spatial,libero_object,libero_goal,libero_10

## Export tasks into the scene pack: make pack TASKS=libero_goal/3,libero_10 (tasks or suites).
pack:
	@tools/setup.sh pack "$(TASKS)"

## The default `bc` checkpoint (what `bc` in a spec resolves to), trained when missing, with
## progress bars: exports the four suites (as make setup-all does), builds, collects 2,000
## demonstration episodes and trains (worker/BC.md: 18 min on 2 cores, measured 2026-12-25). FAULTGRID_BC
## or FAULTGRID_CACHE move it, as they move `bc`.
bc:
	@tools/setup.sh pack libero_spatial,libero_object,libero_goal,libero_10
	$(CARGO) build --release --bin faultgrid
	@out="$${FAULTGRID_BC:-$${FAULTGRID_CACHE:-$$HOME/.cache/faultgrid}/bc/default}"; \
	  if [ -f "$$out/config.json" ] && [ -f "$$out/model.safetensors" ]; then \
	    echo "bc checkpoint already at $$out"; \
	  else \
	    "$${CARGO_TARGET_DIR:-target}/release/faultgrid" backbone train-bc \
	      --suites libero_spatial,libero_object,libero_goal,libero_10 --episodes 50 --inits 25..50 \
	      --noise 0.1 --epochs 200 --hidden 512,512,512 --seed 0 --jobs 2 --out "$$out"; \
	  fi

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
	cd serving && ../.venv-lerobot/bin/python -m mypy src tests
	cd serving && ../.venv-lerobot/bin/python -m pytest -q -p no:cacheprovider

## Benchmarks (env step vs LIBERO's Python step vs bare mj_step; orchestrator grid).
bench:
	@tools/setup.sh bench
	$(CARGO) bench --workspace

fmt:
	$(CARGO) fmt --all
