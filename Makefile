# Two entry points that set everything up themselves: `make test` and `make demo`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test demo lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check gpc viz teachers tests benchmarks
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/gpc teach pendulum --episodes 20 --feedback-rate 0.2 --eval-episodes 5 --policy-out recordings/demo-pendulum.npz

lint: $(STAMP)
	$(BIN)/ruff check gpc viz teachers tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/gp_update.py --quick

clean:
	rm -rf $(VENV) build *.egg-info
