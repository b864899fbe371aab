# beliefdrive top-level entry points. Each target installs missing Debian packages first
# (scripts/install-deps; uses sudo when not root).
JOBS ?= 2
BIN := build/release/apps/beliefdrive/beliefdrive

.PHONY: all deps build demo test test-release test-sanitize test-long closed-loop bench format clean

all: build

deps:
	@scripts/install-deps

build: deps
	cmake --preset release
	cmake --build --preset release -j $(JOBS)

demo: build
	$(BIN) demo --out out/demo

# Release and ASan+UBSan builds, each running the default ctest set (label `long` excluded).
test: deps test-release test-sanitize

test-release:
	cmake --preset release
	cmake --build --preset release -j $(JOBS)
	ctest --preset release

test-sanitize:
	cmake --preset sanitize
	cmake --build --preset sanitize -j $(JOBS)
	ctest --preset sanitize

# Long experiments registered as ctest tests with the label `long` (outside `make test`).
test-long: build
	ctest --test-dir build/release -L long --output-on-failure

# The closed-loop comparison: every scenario x the risk-aware controller and the baselines,
# tabulated by `beliefdrive compare` (docs/closed-loop.md). About an hour on 2 cores.
closed-loop: build
	scripts/closed-loop out/closed-loop

# Benchmarks in the opt-in `native` preset (-march=native; see README "Benchmarks").
bench: build
	cmake --preset native
	cmake --build --preset native -j $(JOBS)
	build/native/bench/vehicle_bench --benchmark_counters_tabular=true
	@if [ -x build/native/bench/terrain_bench ]; then build/native/bench/terrain_bench --benchmark_counters_tabular=true; fi
	@if [ -x build/native/bench/plant_bench ]; then build/native/bench/plant_bench --benchmark_counters_tabular=true; fi
	@if [ -x build/native/bench/sampling_bench ]; then build/native/bench/sampling_bench --benchmark_counters_tabular=true; fi
	build/release/apps/beliefdrive/beliefdrive bench model --samples 2048 --horizon 250
	build/release/apps/beliefdrive/beliefdrive bench control --samples 2048 --horizon 250
	build/release/apps/beliefdrive/beliefdrive bench control --dynamics bicycle --samples 4096 --horizon 250

format:
	find include src apps bench -name '*.h' -o -name '*.cc' | xargs clang-format -i

clean:
	rm -rf build out
