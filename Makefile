# The two commands a newcomer needs: `make demo` (the main job) and `make test`.
# Both run `make setup` first, which is idempotent and fast when already done.
# CI (.ci/run) runs `make lint` (ruff with the rules of pyproject.toml) and then `make test`.
PY := .venv/bin/python

.PHONY: setup test test-slow demo lint assets
setup:
	@bash scripts/setup.sh

test: setup
	$(PY) -m pytest -q -m "not slow" tests

test-slow: setup
	$(PY) -m pytest -q -m slow tests

demo: setup
	$(PY) cli.py demo

lint: setup
	$(PY) -m ruff check .

assets: setup
	$(PY) assets/cad/generate.py
