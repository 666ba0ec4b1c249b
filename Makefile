# Two entry points: `make demo` and `make test`. Both create .venv when missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
export MPLBACKEND := Agg

.PHONY: demo test docs results install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Stamp files re-run the install only when pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[test]"
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed

# The main job: every paper ROA map (Figs. 2, 3 and the r = 3/4 m LQR) into results/.
demo: $(VENV)/.installed
	$(VENV)/bin/jaxacrobot info --model spong
	$(VENV)/bin/jaxacrobot info --model wheeled --r 0.625
	$(VENV)/bin/jaxacrobot reproduce --out results

test: $(VENV)/.installed-test
	$(PY) -m pytest -q

# Every committed result and published table, regenerated with the current code (long; not CI).
results: $(VENV)/.installed
	$(PY) experiments/make_results.py

$(VENV)/.installed-docs: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e ".[docs]"
	touch $@ $(VENV)/.installed

# The API reference from the docstrings (site/index.html); warnings are errors.
docs: $(VENV)/.installed-docs
	@rm -rf site
	$(VENV)/bin/pdoc jaxacrobot --docformat google -o site 2> site.log; status=$$?; cat site.log; \
	  if [ $$status -ne 0 ] || grep -q . site.log; then rm -f site.log; echo "make docs: pdoc warned"; exit 1; fi; rm -f site.log

clean:
	rm -rf $(VENV) build *.egg-info site
