# The README's first two commands are `make demo` and `make test`; both create the
# virtual environment and install the project into it when it is missing.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test simulate bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,plots]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/offboard demo

simulate: $(STAMP)
	$(BIN)/offboard simulate --config config/default.yaml

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/controller_step.py
	$(BIN)/python bench/sim_rtf.py

clean:
	rm -rf $(VENV) out
