# The two commands a user types are `make demo` and `make test`; both build .venv themselves.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Runs a command where vcan0 exists: on a host that has it, else in a User-Mode Linux or
# QEMU guest, whichever boots here (`hil sandbox --check`). Outside CI, where none boots,
# the vcan tests run on the host and skip; with CI=true that is a failure.
SANDBOX_FALLBACK := $(if $(filter true 1 yes,$(CI)),none,host)
# pytest-xdist workers: the host suite on every core; the vcan suite on the guest's CPUs,
# each worker on a vcan pair of its own, which the sandbox creates (VCAN_CHANNELS; the
# number of workers `auto` gives: tests/conftest.py)
WORKERS ?= auto
VCAN_CHANNELS ?= vcan0,vcan1,vcan2,vcan3,vcan4,vcan5,vcan6,vcan7
SANDBOX_BACKEND ?= auto
ON_VCAN := PYTHONUNBUFFERED=1 $(VENV)/bin/hil sandbox --backend $(SANDBOX_BACKEND) \
	--fallback $(SANDBOX_FALLBACK) --channels $(VCAN_CHANNELS) --
SCENARIO ?= scenarios/paper_mixed.toml
PYTEST_ARGS ?=

.PHONY: demo test test-host test-vcan bench lint fuzz clean sysdeps firmware-c fw-node-c

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

sysdeps:
	bash .ci/sysdeps

# The paper comparison over a CAN socket: tables, then fuzzy vs classical, into out/.
demo: $(STAMP) sysdeps fw-node-c
	$(VENV)/bin/lut-gen build specs/paper_fis.toml -o build/paper.flut --report out/lut
	$(VENV)/bin/hil compare --sandbox --scenario $(SCENARIO) --table build/paper.flut \
		--out out/$(basename $(notdir $(SCENARIO)))

# Host tests (in parallel, then those marked serial alone), then the vcan tests inside one
# sandbox boot; each part names its 25 slowest tests. pytest's exit 5 (no test selected, e.g.
# no serial test) is no failure.
test: test-host test-vcan

PYTEST_OK5 := rc=$$?; [ $$rc -eq 5 ] && rc=0; exit $$rc

test-host: $(STAMP) sysdeps fw-node-c
	$(PY) -m pytest -m "not vcan and not serial" -q --timeout=600 -n $(WORKERS) \
		--dist loadscope --durations=25 $(PYTEST_ARGS)
	$(PY) -m pytest -m "serial and not vcan" -q --timeout=600 --durations=25 $(PYTEST_ARGS); \
		$(PYTEST_OK5)

# The paper table the vcan tests use is built here on the host, where it takes seconds, not
# in the guest (an emulated CPU takes minutes): tests/conftest.py takes it when it is the
# spec's (HIL_TEST_PAPER_TABLE).
# So is the bytecode of every module a guest process imports: where PYTHONDONTWRITEBYTECODE
# is set, each process would compile the project's sources anew, and pytest its rewritten
# test modules (collecting here writes them), at ~40x the host's cost under QEMU/TCG.
VCAN_TABLE := build/test-vcan/paper.flut
test-vcan: $(STAMP) sysdeps
	$(VENV)/bin/lut-gen build specs/paper_fis.toml -o $(VCAN_TABLE)
	$(PY) -m compileall -q specfmt lut_gen firmware_py plant_sim hil tests >/dev/null
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -m vcan -q --collect-only -p no:cacheprovider >/dev/null
	HIL_TEST_PAPER_TABLE=$(VCAN_TABLE) $(ON_VCAN) $(PY) -m pytest -m vcan -q --timeout=1200 \
		-n $(WORKERS) --dist loadscope --durations=25 $(PYTEST_ARGS)

bench: $(STAMP) sysdeps
	$(PY) bench/sandbox.py
	$(PY) bench/lut_bench.py
	$(PY) bench/fw_tick.py
	$(PY) bench/firmware_c.py
	$(PY) bench/plant_step.py
	$(ON_VCAN) sh -c '$(PY) bench/vcan_rtt.py && $(PY) bench/hil_rate.py'

# The long fuzz run (the short one is part of `make test`); where gcc exists, the C firmware
# too, each of its answers compared with firmware_py's, without a key and with one.
fuzz: $(STAMP)
	test -f build/paper.flut || $(VENV)/bin/lut-gen build specs/paper_fis.toml -o build/paper.flut
	$(PY) -m hil.studies.fuzz --frames 200000 --table build/paper.flut \
		--firmware $$(command -v gcc >/dev/null 2>&1 \
			&& echo both --key-file scenarios/secured_smoke.key || echo py)

lint: $(STAMP)
	$(PY) -m pip install -q ruff
	$(VENV)/bin/ruff check specfmt lut_gen firmware_py plant_sim hil tests bench

clean:
	rm -rf build out .pytest_cache

# The C twin of firmware_py for the host (libfwcore.so; the tests build it on demand too).
firmware-c:
	$(MAKE) -f firmware_c/Makefile

# fw-node-c, the C node on SocketCAN (`hil run --firmware c`), where a C compiler exists;
# elsewhere one line says it is skipped (hil builds it on demand too).
fw-node-c:
	@if command -v gcc >/dev/null 2>&1; then $(MAKE) -s -f firmware_c/fw_node_c.mk; \
	else echo "fw-node-c: skipped: no gcc on this machine (bash .ci/sysdeps installs it); hil run --firmware c needs it"; fi
