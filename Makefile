# Set-up and the two project commands. `make bench` runs the main job, `make test` the tests;
# both install what a fresh machine lacks first (idempotent, quick when already installed).
PYTHON ?= python3
# CPU build of torch; set TORCH= to keep the one you have, or another spec for a GPU build.
TORCH ?= torch==2.13.0
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup bench test lint

setup:
	@if ! ldconfig -p | grep -q libOSMesa; then \
		echo "installing libosmesa6 (headless MuJoCo rendering)"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq libosmesa6 >/dev/null; \
	fi
	@if [ -n "$(TORCH)" ] && ! $(PYTHON) -c "import torch" 2>/dev/null; then \
		$(PYTHON) -m pip install -q "$(TORCH)"; \
	fi
	$(PYTHON) -m pip install -q -e '.[dev]'

bench: setup
	$(PYTHON) scripts/bench_push.py --out runs/bench_push

test: setup
	$(PYTHON) -m pytest -q

lint:
	$(PYTHON) -m ruff check .
	$(PYTHON) -m ruff format --check .
