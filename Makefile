# The two commands: `make demo` (the main job) and `make test`.
# Each creates .venv with `pip install -e .[test]` when it is missing or stale.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out/demo
# pytest-xdist workers for `make test` (auto: one per core); PYTEST_ARGS: more pytest
# arguments (e.g. PYTEST_ARGS=tests/test_kinematics.py).
TEST_WORKERS ?= auto
PYTEST_ARGS ?=

.PHONY: demo test bench clean avr

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	@bash .ci/install-venv $(PY)
	@touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/scancell demo --out $(OUT)

# numba's cache is filled (.ci/numba_warm.py: a no-op when warm) while the system packages
# and the AVR firmware are checked; then the tests, one file per worker at a time
# (tests/conftest.py groups them).
test: $(VENV)/.installed
	@$(PY) .ci/numba_warm.py & warm=$$!; \
	  bash .ci/system-deps && $(MAKE) --no-print-directory avr; status=$$?; \
	  wait $$warm; exit $$status
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

# The table's AVR firmware and its simavr harness (hardware/avr/).  Without the
# toolchain this warns and goes on (the AVR tests then skip), except under CI=true.
avr:
	@if command -v avr-gcc >/dev/null 2>&1 && [ -e /usr/include/simavr/sim_avr.h -o -e /usr/local/include/simavr/sim_avr.h ]; then \
	  $(MAKE) --no-print-directory -C hardware/avr all; \
	elif [ "$$CI" = true ]; then \
	  echo "error: CI=true but the AVR toolchain is missing (apt-get install -y gcc-avr avr-libc simavr libsimavr-dev)" >&2; exit 1; \
	else \
	  echo "warning: avr-gcc or simavr headers missing: skipping the AVR firmware build (apt-get install -y gcc-avr avr-libc simavr libsimavr-dev)" >&2; \
	fi

bench: $(VENV)/.installed
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache hardware/avr/build
