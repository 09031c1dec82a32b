# vico: `make demo` and `make test` do all the set-up on a fresh Debian machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# Strict editable installs link files, so a new module needs a re-install:
# the stamp depends on every packaged file.
PKG_FILES := $(shell find datasets localizers control reports replay -type f \
	\( -name '*.py' -o -name '*.typed' -o -name '*.urdf' -o -name '*.yaml' -o -name '*.j2' -o -name '*.js' -o -name '*.css' \) 2>/dev/null)

.PHONY: demo test bench lint typecheck syslibs browser clean

demo: $(VENV)/.installed syslibs
	$(VENV)/bin/vico demo

test: $(VENV)/.installed syslibs browser
	$(PY) -m pytest -q

bench: $(VENV)/.installed syslibs
	$(PY) benchmarks/run_all.py

lint: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy -p vico.datasets -p vico.localizers -p vico.control -p vico.reports -p vico.replay

$(PY):
	@echo "vico: creating the virtual environment $(VENV)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(PY) pyproject.toml $(PKG_FILES)
	@echo "vico: installing vico (editable, strict) with the dev extra into $(VENV)"
	$(PY) -m pip install --quiet -e '.[dev]' --config-settings editable_mode=strict
	@# byte-compile vico's own modules once (pip does it for the other packages): where
	@# PYTHONDONTWRITEBYTECODE is set, every command would otherwise compile them again (0.2 s)
	$(PY) -m compileall -q build
	@touch $@

# Open3D needs libusb-1.0 at import time (Debian package libusb-1.0-0).
syslibs:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
		echo "vico: libusb-1.0 is missing (Open3D needs it); installing the Debian package libusb-1.0-0 with apt-get"; \
		$(SUDO) apt-get install -y -q libusb-1.0-0 || { $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q libusb-1.0-0; }; \
	fi

# The report tests drive headless Chromium (Debian packages chromium, chromium-driver).
browser:
	@if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then \
		echo "vico: headless Chromium is missing (the report tests use it); installing the Debian packages chromium and chromium-driver with apt-get"; \
		$(SUDO) apt-get install -y -q chromium chromium-driver || { $(SUDO) apt-get update -q && $(SUDO) apt-get install -y -q chromium chromium-driver; }; \
	fi

clean:
	rm -rf build *.egg-info .pytest_cache .mypy_cache .ruff_cache vico-demo
