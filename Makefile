# Two entry points: `make demo` and `make test`. Both create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test venv clean bench

venv: $(STAMP)

# The tools venv: the drone install (`pip install .`: no torch, acados and casadi 3.8.2 included)
# plus the train/tools/dev extras. torch==2.13.0 first: the CPU wheel (this machine's find-links
# has it), so the extras do not pull a multi-GB CUDA build. constraints.txt pins everything.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e '.[tools,dev,cluster]'
	$(BIN)/python -c "import casadi; assert casadi.__version__ == '3.8.2', casadi.__version__"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

demo: $(STAMP)
	$(BIN)/python -m tools.demo

clean:
	rm -rf $(VENV) out
