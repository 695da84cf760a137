# The README's two commands are `make demo` and `make test`; both set everything up first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: setup demo test bench fidelity clean

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) ./scripts/setup.sh
	touch $(STAMP)

demo: setup
	$(VENV)/bin/agent run --episodes 1 --out runs/demo

# The suite runs with no network but loopback, for every process it starts (scripts/airgapped.py);
# where no network namespace can be made it refuses, unless `make test AIRGAP=socket` accepts a
# socket guard in the pytest process alone.
AIRGAP ?=
test: setup
	AIRGAP=$(AIRGAP) $(PY) scripts/airgapped.py $(PY) -m pytest

bench: setup
	$(PY) -m benchmarks

fidelity: setup
	$(PY) -m sim.fidelity

clean:
	rm -rf $(VENV) runs .pytest_cache
