# The two commands of the README: `make demo` (main job) and `make test` (tests).
# Both set up the virtual environment first (scripts/setup.sh is idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO_INBOX ?= storage/inbox
# training trip: 6 recordings of 10 frames per cultivar (8 training recordings: 80 frames, enough
# for the study's 41 / 74-frame MiniInception pair); held-out trip: 8 of 10 per cultivar (160
# frames, so the 95% intervals of the headline F1s are about 0.1 wide)
DEMO_RECORDINGS ?= 6
DEMO_FRAMES ?= 10
DEMO_HELD_OUT_RECORDINGS ?= 8
DEMO_HELD_OUT_FRAMES ?= 10
# extra config for the main job, e.g. DEMO_SET='--set miniinception.epochs=12' (faster)
DEMO_SET ?=
DEMO_STORAGE ?= storage
# the study's two detectors and the colour-only baseline beside them
DEMO_MODELS ?= miniinception pfh-svm colour-only
# the study's training-set-size pair (trained on the first trip, detected on both)
DEMO_SIZES ?= --train-frames 41 74 --size-models miniinception

.PHONY: setup setup-test demo test lint format bench clean

setup:
	bash scripts/setup.sh

setup-test:
	bash scripts/setup.sh test

# The main job: how hard the simulated scenes are (single-cue rules, read by the reports), a
# simulated field trip of both cultivars (training data) and a second, held-out trip a week
# later (new seeds), each run through the field-trip flow (a real Prefect run on the embedded
# server): ingest, build, train (first trip only: no model yet; MiniInception also on 41 and 74
# frames), detect, evaluate, report. Prints where the reports are. sim-hardness exits 1 while a
# single-cue rule beats F1 0.35 (docs/simulator.md): a finding the reports quote, so the job goes on.
# Its seed is one the simulator's hardness changes were not tried on.
demo: setup
	-$(VENV)/bin/peduncle sim-hardness --frames 10 --seed 4711 --out $(DEMO_STORAGE)/reports/sim-hardness.json
	$(VENV)/bin/peduncle simulate $(DEMO_INBOX)/2026-03-02 --cultivar all --site all --recordings $(DEMO_RECORDINGS) --frames-per-recording $(DEMO_FRAMES) --seed 7 --date 2026-03-02
	$(VENV)/bin/peduncle simulate $(DEMO_INBOX)/2026-03-09 --cultivar all --site all --recordings $(DEMO_HELD_OUT_RECORDINGS) --frames-per-recording $(DEMO_HELD_OUT_FRAMES) --seed 8 --date 2026-03-09
	$(VENV)/bin/peduncle $(DEMO_SET) run field-trip --inbox $(DEMO_INBOX)/2026-03-02 --models $(DEMO_MODELS) $(DEMO_SIZES) --storage $(DEMO_STORAGE)
	$(VENV)/bin/peduncle $(DEMO_SET) run field-trip --inbox $(DEMO_INBOX)/2026-03-09 --split test --models $(DEMO_MODELS) $(DEMO_SIZES) --storage $(DEMO_STORAGE)

# tests run in TEST_WORKERS processes (pytest-xdist), a file's tests in one of them (their
# module fixtures are built once); TEST_WORKERS=0 runs them in this process. TEST_SELECT picks
# the tests: the default leaves out the slow ones; TEST_SELECT= runs every test (as CI does).
TEST_WORKERS ?= 2
TEST_SELECT ?= -m "not slow"
test: setup-test
	$(PY) -m pytest -q $(TEST_SELECT) -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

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
