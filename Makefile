# The two commands README.md promises: `make demo` and `make test`. Each builds .venv/ first.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: setup test test-fast lint typecheck demo bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# Pinned: a CPU build of this torch is on the project machines; a loose spec pulls a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	# Raw Ouster packets: ouster-sdk pins rosbags==0.9.23 (its own bag reader) against our rosbags>=0.10; its packet core needs only numpy.
	$(BIN)/pip install --quiet --no-deps ouster-sdk==1.0.1
	touch $(STAMP)

# Two workers, one per core, each taking whole files (tests/conftest.py says why and which go first).
test: lint typecheck
	$(BIN)/pytest tests -n 2 --dist loadfile

# The edit loop: the unit tests alone, without lint, types or the end-to-end runs (tests/conftest.py says which).
test-fast: setup
	$(BIN)/pytest tests -m "not integration"

# Lint and format check (ruff), configured in pyproject.toml.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# mypy cannot follow the editable install's import hook, so it checks a tree of links named like the package.
typecheck: setup
	@mkdir -p build/typecheck/topotraj && touch build/typecheck/topotraj/__init__.py
	@for f in toolkit models cli schemas; do ln -sfn ../../../$$f build/typecheck/topotraj/$$f; done
	cd build/typecheck && ../../$(BIN)/mypy --config-file ../../pyproject.toml -p topotraj

demo: setup
	$(BIN)/topotraj demo --out demo-output

# The benchmarks print their figures and the machine; docs/benchmarks.md records them. Minutes, not seconds.
bench: setup
	$(BIN)/python bench/bench_bev.py
	$(BIN)/python bench/bench_metrics.py
	$(BIN)/python bench/bench_synth.py
	$(BIN)/python bench/bench_loader.py
	$(BIN)/python bench/bench_ingest.py
	$(BIN)/python bench/bench_train.py

clean:
	rm -rf $(VENV) demo-output .pytest_cache
