# The two commands of the README: `make demo` (main job) and `make test` (tests).
# Both set up the virtual environment first (scripts/setup.sh is idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_INBOX ?= storage/inbox
DEMO_RECORDINGS ?= 4
DEMO_FRAMES ?= 10
# extra config for the main job, e.g. DEMO_SET='--set miniinception.epochs=12' (faster)
DEMO_SET ?=
DEMO_STORAGE ?= storage
# the study's two detectors and the colour-only baseline beside them
DEMO_MODELS ?= miniinception pfh-svm colour-only

.PHONY: setup setup-test demo test lint format bench clean

setup:
	bash scripts/setup.sh

setup-test:
	bash scripts/setup.sh test

# The main job: a simulated field trip of both cultivars (training data) and a second, held-out
# trip a week later (new seeds), each run through the field-trip flow (a real Prefect run on the
# embedded server): ingest, build, train (first trip only: no model yet), detect, evaluate,
# report. Prints where the reports are.
demo: setup
	$(VENV)/bin/peduncle simulate $(DEMO_INBOX)/2026-03-02 --cultivar all --site all --recordings $(DEMO_RECORDINGS) --frames-per-recording $(DEMO_FRAMES) --seed 7 --date 2026-03-02
	$(VENV)/bin/peduncle simulate $(DEMO_INBOX)/2026-03-09 --cultivar all --site all --recordings 2 --frames-per-recording 6 --seed 8 --date 2026-03-09
	$(VENV)/bin/peduncle $(DEMO_SET) run field-trip --inbox $(DEMO_INBOX)/2026-03-02 --models $(DEMO_MODELS) --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle $(DEMO_SET) run field-trip --inbox $(DEMO_INBOX)/2026-03-09 --split test --models $(DEMO_MODELS) --storage $(DEMO_STORAGE)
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
	$(VENV)/bin/peduncle bench --quick

clean:
	rm -rf $(VENV) build dist *.egg-info
