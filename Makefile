# Quick start: `make run` (set up .venv with the runtime, reproduce the paper, run the default
# sweep, into out/: the committed results/ stay as they are) and `make test` (add the dev tools,
# run lint, the layer contracts, the tests and the docs build).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# what is installed: the runtime alone (make run), with the optional studies' extras (the shipped
# studies need optax and diffrax), or with every dev tool (make test)
RUNTIME := $(VENV)/.runtime
STUDIES := $(VENV)/.studies
DEV := $(VENV)/.dev

.PHONY: run sweeps designs certify bench browser test test-all lint format clean docs

$(RUNTIME): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $(RUNTIME)

$(STUDIES): $(RUNTIME)
	$(BIN)/python -m pip install --quiet -e '.[search,bench]'
	touch $(STUDIES)

$(DEV): $(RUNTIME)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(DEV)

run: $(RUNTIME)
	$(BIN)/auvjax reproduce --out out/paper
	$(BIN)/auvjax sweep sweeps/default.toml --out out/default --resume

# Each shipped sweep, then its explorer page (results/NAME/explore.html, from the worst cases'
# trajectories the sweep saved in results/NAME/trajectories.parquet; Bokeh installed when missing).
sweeps: $(RUNTIME)
	@$(BIN)/python -c "import bokeh" 2>/dev/null || $(BIN)/python -m pip install --quiet -e '.[explore]'
	for s in paper current gains default saturation model_error thrust estimate disturbances compare ilos_saturated; do \
	  $(BIN)/auvjax sweep sweeps/$$s.toml --resume --no-progress || exit 1; \
	  $(BIN)/auvjax explore results/$$s || exit 1; done
	$(BIN)/auvjax report results/saturation

# The README's gain designs (auvjax tune): two scenarios, free, inside Theorem 1, with a force
# limit, and the ILOS baseline tuned on the same conditions.
designs: $(STUDIES)
	$(BIN)/auvjax tune sweeps/tune_current.toml --objective mean:iae_pos --out results/tune/current_range
	$(BIN)/auvjax tune sweeps/tune_current.toml --objective mean:iae_pos --theorem --out results/tune/current_range-theorem
	$(BIN)/auvjax tune sweeps/tune_current.toml --objective mean:iae_pos --force-limit 2000 --out results/tune/current_range-force
	$(BIN)/auvjax tune sweeps/tune_thrust.toml --out results/tune/thrust_limit
	$(BIN)/auvjax tune sweeps/tune_thrust.toml --theorem --out results/tune/thrust_limit-theorem
	$(BIN)/auvjax tune sweeps/tune_thrust.toml --controller ilos --out results/tune/thrust_limit-ilos

# The README's certified tube (auvjax certify, the paper's box) and what each of its choices buys.
certify: $(STUDIES)
	$(BIN)/auvjax certify --out results/certify
	$(BIN)/python benchmarks/certify_choices.py

bench: $(STUDIES)
	benchmarks/bench.sh

# The report test opens the HTML in a real headless browser: Debian's chromium, installed when
# missing and we are root (as in CI); without it that one test is skipped and says so.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 \
	  && (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1; } \
	  || echo "note: no Chromium here; the browser check of auvjax report will be skipped"

test: $(DEV) browser
	$(BIN)/ruff check auvjax tests benchmarks
	$(BIN)/ruff format --check auvjax tests benchmarks
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -n 2
	$(MAKE) --no-print-directory docs

# The docs site (mkdocs, material, mkdocstrings) from docs/ into site/; --strict: a broken link or
# cross-reference fails the build. The docs extra is installed once, again when pyproject.toml changes.
docs: $(RUNTIME)
	@[ $(VENV)/.docs -nt pyproject.toml ] || { $(BIN)/python -m pip install --quiet -e '.[docs]' && touch $(VENV)/.docs; }
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

test-all: $(DEV)
	$(BIN)/python -m pytest -n 2 -m ''

lint: $(DEV)
	$(BIN)/ruff check auvjax tests benchmarks

format: $(DEV)
	$(BIN)/ruff format auvjax tests benchmarks
	$(BIN)/ruff check --fix auvjax tests benchmarks

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache out site
