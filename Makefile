# Two entry points that set everything up themselves: `make test` and `make demo`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: test demo lint bench reproduce clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check gpc viz teachers tests benchmarks docs
	$(BIN)/python -m pytest -q -n auto --dist loadgroup

demo: $(STAMP)
	$(BIN)/gpc teach pendulum --episodes 20 --feedback-rate 0.2 --eval-episodes 5 --policy-out recordings/demo-pendulum.npz --overwrite

lint: $(STAMP)
	$(BIN)/ruff check gpc viz teachers tests benchmarks docs

bench: $(STAMP)
	$(BIN)/python benchmarks/gp_update.py
	$(BIN)/python benchmarks/dashboard.py
	$(BIN)/python benchmarks/learning.py

# `make reproduce BACKEND=ray` runs on a local Ray; add ADDRESS=auto (or ray://HOST:PORT) for a cluster.
BACKEND ?= local
ADDRESS ?=
reproduce: $(STAMP)
	$(BIN)/gpc reproduce all --backend $(BACKEND) $(if $(ADDRESS),--address $(ADDRESS))

clean:
	rm -rf $(VENV) build *.egg-info
