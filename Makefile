# s2r — everyday commands. `make demo` and `make test` install first when needed.
PY      ?= python3.11
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.s2r-installed
# openpi's own client in its own venv (it pins numpy<2): tests/test_openpi_client.py runs it.
# Inside $(VENV), so that git ignores it and removing the venv removes it too.
OPENPI_VENV  ?= $(VENV)/openpi
OPENPI_STAMP := $(OPENPI_VENV)/.openpi-client-installed
DEMO    ?= demo
N_DEMO  ?= 2
export MUJOCO_GL ?= egl
export LP_NUM_THREADS ?= 1

.PHONY: install openpi-client demo test test-fast lint format bench docs clean

install: $(STAMP) $(OPENPI_STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[lerobot,dev,ray]'
	touch $(STAMP)

openpi-client: $(OPENPI_STAMP)

$(OPENPI_STAMP):
	test -x $(OPENPI_VENV)/bin/python || $(PY) -m venv $(OPENPI_VENV)
	$(OPENPI_VENV)/bin/python -m pip install -q 'openpi-client==0.1.2' 'typing_extensions>=4.5'
	touch $(OPENPI_STAMP)

# The main job on the embedded defaults: experts in PyBullet, calibrate + replay them on the
# embedded lab (franky -> franky-sim), a sim baseline replay, LeRobot export, gap report.
demo: install
	$(BIN)/s2r generate-experts --n-per-task $(N_DEMO) --out $(DEMO)/experts --resume
	$(BIN)/s2r calibrate --experts $(DEMO)/experts --episode 0 --backend lab
	$(BIN)/s2r replay --experts $(DEMO)/experts --backend lab --out $(DEMO)/runs/lab --resume
	$(BIN)/s2r replay --experts $(DEMO)/experts --backend sim --out $(DEMO)/runs/sim --resume
	$(BIN)/s2r export-lerobot --source $(DEMO)/runs/lab --out $(DEMO)/datasets/lab --repo-id local/s2r_demo_lab --resume
	$(BIN)/s2r gap-report --experts $(DEMO)/experts --session $(DEMO)/runs/lab --baseline $(DEMO)/runs/sim --out $(DEMO)/reports/lab --overwrite

# Every test, the slow end-to-end ones included (that is what CI runs).
test: install
	$(BIN)/python -m pytest -q -p no:cacheprovider --timeout=1200

# The fast default set while developing.
test-fast: install
	$(BIN)/python -m pytest -q -m "not slow" --timeout=300

lint: install
	$(BIN)/ruff check s2r_cli tests bench
	$(BIN)/ruff format --check s2r_cli tests bench
	$(BIN)/mypy

format: install
	$(BIN)/ruff format s2r_cli tests bench
	$(BIN)/ruff check --fix s2r_cli tests bench

bench: install
	@for f in bench/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

docs: install
	$(BIN)/python docs/gen_cli.py > docs/cli.md
	$(BIN)/python docs/gen_tree.py

clean:
	rm -rf $(DEMO) .pytest_cache .mypy_cache .ruff_cache
