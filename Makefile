# One command each on a fresh machine: `make demo` (the main job) and `make test` (the tests).
# Both run `setup` first; `setup` is idempotent and only reinstalls when a pin or setup.py changes.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PEER_VENV := .venv-peer
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
PEER_STAMP := $(PEER_VENV)/.setup-stamp
# Keep DDS discovery on loopback for every node started from here (these machines allow no
# multicast on the network interface); the Python entry points set it too.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_LOG_DIR ?= $(CURDIR)/.ros_log
OUT ?= out/demo-$(shell date +%Y%m%d-%H%M%S)
JOBS ?= 2
# pytest-xdist workers of `make test`; WORKERS=0 runs the tests in one process, in order.
WORKERS ?= 3

.PHONY: setup setup-peer demo test bench lint clean

setup: $(STAMP)

# The last step compiles the model's numba kernels into their on-disk cache once (about 40 s
# cold), as pip compiles .pyc: otherwise every first process (a node, a test worker) compiles
# them again.

$(STAMP): requirements/runtime.txt requirements/test.txt requirements/constraints.txt setup.py package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip==26.3
	$(BIN)/python -m pip install -q --disable-pip-version-check \
	    -r requirements/runtime.txt -r requirements/test.txt -c requirements/constraints.txt
	$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(BIN)/python -m virtual_patient.model
	touch $(STAMP)

# simglucose is the validation peer; it lives in its own venv (it pins an old gym) and is only
# needed to regenerate the reference traces and for the benchmark.
setup-peer: $(PEER_STAMP)

$(PEER_STAMP): requirements/peer.txt
	test -x $(PEER_VENV)/bin/python || $(PYTHON) -m venv $(PEER_VENV)
	$(PEER_VENV)/bin/python -m pip install -q --disable-pip-version-check -r requirements/peer.txt
	touch $(PEER_STAMP)

demo: setup
	$(BIN)/t1d-ap trial scenarios/day_24h.yaml --patients adults --speed max \
	    --jobs $(JOBS) --seed 1 --out $(OUT)

# Three workers on two cores: a third of a ROS test's time is waiting on its processes, so two
# workers left the cores 29 % idle (BENCHMARKS.md, "The test suite"). At this load the recorder
# once lost messages; the 20-ms heartbeat and deeper writer histories fixed that (issue 8).
test: setup
	$(BIN)/python -m pytest -n $(WORKERS) --dist loadgroup --timeout 600 test

bench: setup setup-peer
	$(BIN)/python bench/bench_simulator.py --peer-python $(PEER_VENV)/bin/python
	$(BIN)/python bench/bench_trial.py --repeat 3
	$(BIN)/python bench/bench_predictor.py --write-models --out out/bench_predictor.json
	$(BIN)/python bench/bench_strategies.py --out out/bench_strategies.json
	$(BIN)/python bench/bench_gym.py --peer-python $(PEER_VENV)/bin/python

clean:
	rm -rf out .ros_log build install log
