# make demo   the main job        make test   the whole test suite        make bench   benchmarks
# make models   record the training drives and train the shipped models again
# Each target creates .venv and installs what it needs on first use; later runs skip that.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test check bench models clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,train,cluster]'
	@touch $@

demo: $(STAMP)
	$(PY) -m services.cli up --scenario scene5_gravel --backend rca --timeout 300 \
		--record sessions/demo --snapshot out/demo

# two lanes side by side: the files that run the stack at real time (marked realtime) one at
# a time, first in line for the CPU (their bounds are in wall time), and the tests in sensor
# time on one worker per core (pytest-xdist; a file's tests on one worker, so a module's
# fixture is built once) at the lowest priority, taking what the real-time stacks leave.
# The type check runs beside them at the lowest priority too.  The sensor lane's output and
# the type check's follow the real-time lane's.
test: $(STAMP)
	$(PY) -m ruff check .
	@log=$$(mktemp); types=$$(mktemp); \
		nice -n 19 $(PY) -m pytest -n auto --dist loadfile -m "not realtime" --durations=25 >$$log 2>&1 & \
		lane=$$!; nice -n 19 $(PY) -m mypy >$$types 2>&1 & checker=$$!; \
		$(PY) -m pytest -m realtime --durations=10; realtime=$$?; \
		wait $$lane; sensor=$$?; wait $$checker; mypy=$$?; \
		cat $$log $$types; rm -f $$log $$types; \
		test $$sensor -eq 0 && test $$realtime -eq 0 && test $$mypy -eq 0

# the quick lane while you work: lint, types and the tests that start no stack and take
# no more than a second or so (under a minute on 2 cores); make test runs everything
check: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy
	$(PY) -m pytest -q -n auto --dist loadfile -m "not integration and not slow"

# every benchmark but the soak, which runs half an hour on its own: python -m bench.soak
bench: $(STAMP)
	@set -e; for f in bench/[a-z]*.py; do \
		test $$f = bench/soak.py && continue; \
		echo "== $$f"; $(PY) -m bench.$$(basename $$f .py); done

# the shipped models: two simulated training drives, then the paper's settings (~25 min, 2 cores)
models: $(STAMP)
	$(PY) -m services.cli sim --scenario collect --seed 0 --jpeg 90 --record sessions/collect_s0.mcap
	$(PY) -m services.cli sim --scenario collect --seed 1 --jpeg 90 --record sessions/collect_s1.mcap
	$(PY) -m services.cli train all sessions/collect_s0.mcap sessions/collect_s1.mcap \
		-o models --profile paper

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
