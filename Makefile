# The two commands of the README: `make demo` (main job) and `make test` (tests).
# Both set up the virtual environment first (scripts/setup.sh is idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_OUT ?= storage/inbox/demo
DEMO_STORAGE ?= storage

.PHONY: setup setup-test demo test lint format bench clean

setup:
	bash scripts/setup.sh

setup-test:
	bash scripts/setup.sh test

demo: setup
	$(VENV)/bin/peduncle simulate $(DEMO_OUT) --cultivar all --site all --recordings 4 --frames-per-recording 6 --seed 7
	$(VENV)/bin/peduncle ingest $(DEMO_OUT)/recordings --annotations $(DEMO_OUT)/annotations --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle build --storage $(DEMO_STORAGE) --fruit-labels $(DEMO_OUT)/ground_truth
	$(VENV)/bin/peduncle train --model pfh-svm --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle train --model miniinception --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle detect --model pfh-svm-all --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle detect --model miniinception-all --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle sim-hardness --frames 10 --json $(DEMO_STORAGE)/reports/sim-hardness.json

test: setup-test
	$(PY) -m pytest -q -m "not slow"

lint: setup-test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format:
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: setup
	$(PY) -m benchmarks --quick

clean:
	rm -rf $(VENV) build dist *.egg-info
