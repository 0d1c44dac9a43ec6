# Two commands on a fresh machine: `make demo` and `make test`.
# Both create .venv and install feelit with its test extra when missing, and the
# one system library open3d needs here (Debian libusb-1.0-0) when it is missing (with sudo when
# not root; without sudo it prints the one command to run as root and stops).
# The Python that creates .venv (>= 3.10): `make test PYTHON=python3.10` on Ubuntu 22.04 / ROS 2 Humble
# when python3 is another version. .venv is made once: `make clean` before switching Pythons.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.feelit-installed

.PHONY: setup test demo bench fuzz clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@ldconfig -p | grep -q 'libusb-1.0.so' || { \
	  echo "installing libusb-1.0-0 (needed by open3d)"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; \
	  elif command -v sudo >/dev/null 2>&1; then SUDO=sudo; \
	  else echo "open3d needs libusb-1.0-0: run 'apt-get install libusb-1.0-0' as root, then make again"; exit 1; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libusb-1.0-0; }
	@test -x $(VENV)/bin/pip || { \
	  command -v $(PYTHON) >/dev/null 2>&1 || { \
	    echo "PYTHON=$(PYTHON) not found: run make with PYTHON=python3.10 (or newer, or its full path)"; exit 1; }; \
	  $(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 10))' || { \
	    echo "feelit needs Python >= 3.10; PYTHON=$(PYTHON) is $$($(PYTHON) --version 2>&1):" \
	         "run make with PYTHON=python3.10 (or newer)"; exit 1; }; \
	  rm -rf $(VENV); $(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); \
	    echo "$(PYTHON) -m venv failed; on Debian/Ubuntu install its venv package:" \
	         "'sudo apt-get install python3.$$($(PYTHON) -c 'import sys; print(sys.version_info[1])')-venv'," \
	         "then make again"; exit 1; }; }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@# ur_rtde's control script, for the controller-side force guard (drivers/ur_guard.py)
	$(PY) -m drivers.ur_guard fetch
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider

# the fuzz suite (tests/fuzz) with FUZZ_EXAMPLES examples per property instead of make test's 25,
# printing the cases and outcome counts of each property (docs/readme/fuzz.md has one run's)
FUZZ_EXAMPLES ?= 1000
fuzz: $(STAMP)
	@rm -f .fuzz-report.jsonl
	FEELIT_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) FEELIT_FUZZ_REPORT=$(CURDIR)/.fuzz-report.jsonl \
	  $(PY) -m pytest -q -p no:cacheprovider tests/fuzz; rc=$$?; \
	  $(PY) tests/fuzz/fuzz_report.py .fuzz-report.jsonl; rm -f .fuzz-report.jsonl; exit $$rc

demo: $(STAMP)
	$(VENV)/bin/feelit demo

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
