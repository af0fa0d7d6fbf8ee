# mogeflow: `make demo` runs the main job on the built-in corpus, `make test` runs the tests.
# Both create .venv on first use, so each works alone on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1
export MPLBACKEND := Agg
export VTK_DEFAULT_OPENGL_WINDOW := vtkEGLRenderWindow

.PHONY: venv demo test test-properties test-browser lab bench lint clean

venv: $(STAMP)

# torch first, pinned: an unpinned torch would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev]"
	$(PY) -m ipykernel install --sys-prefix > /dev/null
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m mogeflow.cli demo

test: $(STAMP)
	$(PY) -m pytest

# The property tests only, exploring: fresh examples every run and many more of them
# (`make test` draws the same few each run, so it cannot fail by chance).
test-properties: $(STAMP)
	$(PY) -m pytest -q -m hypothesis --hypothesis-profile=properties

# JupyterLab on 127.0.0.1 driven by Debian's chromium (apt-get install chromium chromium-driver).
test-browser: $(STAMP)
	MOGEFLOW_BROWSER_TESTS=1 $(PY) -m pytest tests/browser -q

lab: $(STAMP)
	$(VENV)/bin/jupyter lab --ip=127.0.0.1 --no-browser notebooks/

bench: $(STAMP)
	$(PY) -m bench

lint: $(STAMP)
	$(VENV)/bin/ruff check mogeflow data_prep tests bench

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
