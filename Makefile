# LatentHuman for Blender: every set-up step a fresh clone needs.
#   make test     create .venv if missing, install everything, run the default tests (<= 10 min on 2 cores)
#   make test-all the same with the slow tier (full fits, fine-tuning, real data)
#   make demo     the main job: run the whole product headless (see README)
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
BLENDER_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py
VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)

.PHONY: setup test test-all test-versions lint extension extension-platforms validate clean demo doc-images

setup: $(VENV)/.installed

# torch's CPU build: from PyTorch's CPU index where it can be reached (PyPI's torch for Linux brings several GB of
# CUDA packages); otherwise from pip's own configuration (on the build machines a local CPU wheel that pip finds)
TORCH_PIN := $(shell sed -n 's/^ *"\(torch==[^"]*\)".*/\1/p' pyproject.toml | head -1)
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@if $(PY) -c "import urllib.request; urllib.request.urlopen('$(TORCH_CPU_INDEX)/torch/', timeout=5)" 2>/dev/null; then \
	  echo "torch: the CPU build from $(TORCH_CPU_INDEX)"; \
	  $(PY) -m pip install --quiet --disable-pip-version-check '$(TORCH_PIN)' --index-url $(TORCH_CPU_INDEX) || exit 1; \
	else echo "torch: $(TORCH_CPU_INDEX) not reachable; pip's configured indexes and find-links provide it"; fi
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[train,dev]'
	touch $@

test: setup
	$(PY) -m pytest -q --durations=25

test-all: setup
	$(PY) -m pytest -q -m '' --durations=25

# the Blender tests (tests/blender) on every supported Blender: one cached venv per LTS bpy wheel
# (major.minor:exact), then 5.0 in the main venv
BPY_LTS ?= 4.2:4.2.23 4.5:4.5.17
# the pins of pyproject.toml (the one list; core/dependencies.py's are checked against it by tests/test_cli.py),
# without bpy (each venv brings its own), with the train extra and pytest
DEPS := $(shell $(PYTHON) -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
  print(' '.join(repr(d) for d in p['dependencies'] + p['optional-dependencies']['train'] if not d.startswith('bpy')))") pytest
test-versions: setup
	@for pair in $(BPY_LTS); do \
	  mm=$${pair%%:*}; v=$${pair##*:}; venv=.venv-bpy$$mm; \
	  if [ ! -f $$venv/.installed-$$v ]; then \
	    rm -rf $$venv && $(PYTHON) -m venv $$venv && \
	    $$venv/bin/pip install --quiet --disable-pip-version-check "bpy==$$v" $(DEPS) && \
	    $$venv/bin/pip install --quiet --disable-pip-version-check --no-deps -e . && touch $$venv/.installed-$$v || exit 1; \
	  fi; \
	  echo "== Blender $$v (bpy wheel) =="; $$venv/bin/python -m pytest -q tests/blender || exit 1; \
	done
	@echo "== Blender 5.0.1 (bpy wheel) =="; $(PY) -m pytest -q tests/blender

lint: setup
	$(VENV)/bin/ruff check .

validate: setup
	$(PY) $(BLENDER_EXT) validate .

extension: setup validate
	mkdir -p dist
	rm -f dist/latenthuman-$(VERSION).zip
	$(PY) $(BLENDER_EXT) build --source-dir . --output-filepath dist/latenthuman-$(VERSION).zip

# one zip per platform with scipy, scikit-image, trimesh, roma, safetensors and threadpoolctl bundled as wheels
extension-platforms: setup validate
	$(PY) tools/platform_zips.py --out dist

clean:
	rm -rf dist build *.egg-info

demo: setup
	$(PY) -m latenthuman demo --out out

# the pictures of the README and docs/, made by the demo
doc-images: demo
	cp out/demo.png docs/images/demo_bodies.png
	cp out/interpolation/contact_sheet.png docs/images/interpolation.png
