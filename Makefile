# Set-up installs torch==2.13.0 first (a CPU build on this machine); a bare `torch`
# requirement would pull a several-GB CUDA build.
PY := .venv/bin/python

.PHONY: venv demo test test-slow lint bench clean

.venv/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	# an editable install leaves our sources uncompiled, and where PYTHONDONTWRITEBYTECODE
	# is set every process would compile them again (about 0.2 s a start)
	$(PY) -m compileall -q lsindy_torch
	touch $@

venv: .venv/.installed

demo: venv
	.venv/bin/lsindy-train

test: venv
	$(PY) -m pytest -q

test-slow: venv
	$(PY) -m pytest -q -m slow

# ruff's rules and version: pyproject.toml ([tool.ruff], the dev extra)
lint: venv
	$(PY) -m ruff check lsindy_torch tests scripts

bench: venv
	$(PY) scripts/bench_speed.py

clean:
	rm -rf outputs/train outputs/multirun .pytest_cache
