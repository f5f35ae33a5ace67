# Set-up and the two project commands. `make bench` runs the main job, `make test` the tests;
# both install what a fresh machine lacks first (idempotent, quick when already installed).
#
# Where: the active virtual environment if make runs inside one; otherwise ./.venv, created on
# first use (pip refuses to install into an externally managed system Python, PEP 668).
# `make PYTHON=/path/to/python ...` picks an interpreter explicitly.
VENV ?= .venv
IN_VENV := $(shell python3 -c 'import sys; print(int(sys.prefix != sys.base_prefix))' 2>/dev/null)
ifeq ($(IN_VENV),1)
PYTHON ?= python3
else
PYTHON ?= $(VENV)/bin/python
endif
# CPU build of torch; set TORCH= to keep the one you have, or another spec for a GPU build.
TORCH ?= torch==2.13.0
EXTRAS ?= dev,rl
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup bench test lint

setup:
	@if [ "$(PYTHON)" = "$(VENV)/bin/python" ] && [ ! -x "$(PYTHON)" ]; then \
		if ! python3 -c "import ensurepip" 2>/dev/null && command -v apt-get >/dev/null; then \
			echo "installing python3-venv (to create $(VENV))"; \
			SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
			$$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq python3-venv >/dev/null; \
		fi; \
		echo "creating $(VENV) (no active virtual environment; activate one to use it instead)"; \
		python3 -m venv $(VENV) || { echo "python3 -m venv failed: install the venv package \
			(python3-venv) or activate a virtual environment"; exit 1; }; \
	fi
	@if ! { ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null; } | grep -q libOSMesa; then \
		if command -v apt-get >/dev/null; then \
			echo "installing libosmesa6 (headless MuJoCo rendering)"; \
			SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
			$$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libosmesa6 >/dev/null; \
		else \
			echo "NOTE: no OSMesa library found and no apt-get to install it. Headless rendering"; \
			echo "  (render_mode='rgb_array', the rendering tests) needs OSMesa with MUJOCO_GL=osmesa:"; \
			echo "  Fedora 'dnf install mesa-libOSMesa', Arch 'pacman -S mesa', conda 'mesalib';"; \
			echo "  or set MUJOCO_GL=egl (GPU) / glfw (a display) instead."; \
		fi; \
	fi
	@if [ -n "$(TORCH)" ] && ! $(PYTHON) -c "import torch" 2>/dev/null; then \
		$(PYTHON) -m pip install -q "$(TORCH)"; \
	fi
	$(PYTHON) -m pip install -q -e '.[$(EXTRAS)]'

bench: setup
	$(PYTHON) scripts/bench_push.py --out runs/bench_push

# The suite on TEST_WORKERS processes (pytest-xdist; each test file stays on one, so its
# module fixtures are built once); TEST_WORKERS=0 runs it in this process. Then the tests
# marked `alone` (a CPU-time budget that the other worker's load would inflate) on their own.
TEST_WORKERS ?= 2

test: setup
	$(PYTHON) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not alone"
	$(PYTHON) -m pytest -q -p no:xdist -m alone

lint:
	$(PYTHON) -m ruff check .
	$(PYTHON) -m ruff format --check .
