# marl-trl: `make demo` runs the main job, `make test` the default test suite, `make test-slow` the learning tests that
# reproduce paper results (pytest's `slow` marker; CI runs both), `make bench` the env benchmark.
# All three install the tested dependency set pinned in requirements.lock; `make lock` regenerates it from
# pyproject.toml, `make test-latest` runs the suite on the newest versions pyproject allows and `make test-floor` on
# the oldest TorchRL it allows (each in a separate venv).
PYTHON ?= python3
VENV ?= .venv
LATEST_VENV ?= .venv-latest
FLOOR_VENV ?= .venv-floor
# the oldest TorchRL pyproject.toml admits, for `make test-floor`
FLOOR_PINS ?= torchrl==0.14.1 tensordict==0.14.3
LOCK ?= requirements.lock
# torch first, from the CPU wheel this machine keeps on disk, so no dependency pulls a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
PIP_SPEC ?= pip==26.3.1
UV_SPEC ?= uv==0.13.15
# pytest-xdist workers for `make test` (each test process runs torch on 1 thread: tests/conftest.py)
TEST_WORKERS ?= auto
PY := $(VENV)/bin/python
PIP := $(PY) -m pip

.PHONY: venv install install-test install-bench install-docs test test-slow docs demo bench lock test-latest test-floor clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet "$(PIP_SPEC)"

venv: $(PY)
	$(PIP) install --quiet "$(TORCH_SPEC)"

install: venv
	$(PIP) install --quiet -c $(LOCK) -e .

install-test: venv
	$(PIP) install --quiet -c $(LOCK) -e ".[test]"

install-bench: venv
	$(PIP) install --quiet -c $(LOCK) -e ".[bench]"

install-docs: venv
	$(PIP) install --quiet -c $(LOCK) -e ".[docs]"

test: install-test
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m "not slow"

test-slow: install-test
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal -m slow

# the docs site, built strict: a broken link, a missing page or an unknown API name fails
docs: install-docs
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict  # not --quiet: it hides the warnings strict counts

demo: install
	$(PY) -m marl_trl demo

bench: install-bench
	$(PY) benchmarks/env_throughput.py

# Regenerate the pins (every extra, for this platform and CPython 3.11) with uv's resolver. Local wheel folders
# (pip's PIP_FIND_LINKS here) are passed to uv so that torch resolves to the CPU wheel, not PyPI's CUDA build.
lock: venv
	$(PIP) install --quiet "$(UV_SPEC)"
	echo "$(TORCH_SPEC)" > $(VENV)/torch-pin.txt
	links="$${UV_FIND_LINKS:-$${PIP_FIND_LINKS:-}}"; if [ -n "$$links" ]; then export UV_FIND_LINKS="$$links"; fi; \
	$(VENV)/bin/uv pip compile pyproject.toml --extra test --extra bench --extra ray --extra docs --python-version 3.11 \
		--constraint $(VENV)/torch-pin.txt --custom-compile-command "make lock" --no-emit-find-links \
		--no-emit-index-url --quiet --output-file $(LOCK)

# The newest releases pyproject.toml allows, in their own venv: how the next upstream break is found first.
test-latest:
	test -x $(LATEST_VENV)/bin/python || $(PYTHON) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --quiet "$(TORCH_SPEC)"
	$(LATEST_VENV)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[test]"
	$(LATEST_VENV)/bin/python -m pip list --format=freeze > $(LATEST_VENV)/versions.txt
	$(LATEST_VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal

# The oldest TorchRL pyproject.toml allows (FLOOR_PINS), everything else as locked, in its own venv: the lower
# bound is tested, not assumed (marl_trl/compat.py holds what differs between the releases).
test-floor:
	test -x $(FLOOR_VENV)/bin/python || $(PYTHON) -m venv $(FLOOR_VENV)
	$(FLOOR_VENV)/bin/python -m pip install --quiet "$(PIP_SPEC)"
	$(FLOOR_VENV)/bin/python -m pip install --quiet "$(TORCH_SPEC)"
	grep -v -E '^(torchrl|tensordict)==' $(LOCK) > $(FLOOR_VENV)/floor.lock
	$(FLOOR_VENV)/bin/python -m pip install --quiet -c $(FLOOR_VENV)/floor.lock -e ".[test]" $(FLOOR_PINS)
	$(FLOOR_VENV)/bin/python -m pip list --format=freeze > $(FLOOR_VENV)/versions.txt
	$(FLOOR_VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal

clean:
	rm -rf $(VENV) $(LATEST_VENV) $(FLOOR_VENV) build *.egg-info
