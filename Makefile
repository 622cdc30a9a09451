# hexdaq: `make demo` runs the default simulated campaign end to end, `make test` the whole suite.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    := demo-output

.PHONY: venv demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	mkdir -p $(OUT)
	$(BIN)/daq probe examples/rig.toml
	$(BIN)/daq check examples/campaign.toml
	$(BIN)/daq run examples/campaign.toml --out $(OUT)/run.h5 --force
	$(BIN)/daq inspect $(OUT)/run.h5
	$(BIN)/daq synth $(OUT)/synth.h5 --model examples/hexaslide.toml --postures 100 --seed 1 --force
	$(BIN)/daq identify $(OUT)/synth.h5 --holdout 0.2 --seed 1 \
		--json $(OUT)/identify.json --out-model $(OUT)/identified.toml

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache .hypothesis
