# The two front-door commands: `make demo` and `make test`. Both build .venv from scratch
# when it is missing or stale, so a fresh clone needs nothing else.
SHELL := /bin/bash
.SHELLFLAGS := -o pipefail -c
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check
STAMP  := $(VENV)/.installed
DEMO_OUT ?= demo-output

.PHONY: install demo test bench clean browser gltf-validator dist dist-check

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	@echo "installing torch 2.13.0 (CPU) first, then vizcraft and its dependencies..."
	@# (pip's notes about this machine's unused local index folders are filtered out;
	@# pipefail keeps a failing install a failure)
	@$(PIP) install -q "torch==2.13.0" 2>&1 | { grep -v "is ignored: it is neither" || true; }
	@$(PIP) install -q -e ".[test]" 2>&1 | { grep -v "is ignored: it is neither" || true; }
	@$(PY) -c "import vizcraft, torch, trimesh, moderngl; assert torch.__version__.startswith('2.13.0'), torch.__version__"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/vizcraft demo -o $(DEMO_OUT)

# Debian's chromium for the browser tests of `vizcraft ui` (Playwright drives it); without
# root or network the browser tests skip and say so
browser:
	@command -v chromium >/dev/null 2>&1 || { echo "installing Debian's chromium for the browser tests..."; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 \
	  || echo "could not install chromium: the browser tests will be skipped"; }

# the Khronos glTF validator (npm gltf-validator) for the GLB tests, out of the repository;
# without node or network those tests skip and say so
NODE_PREFIX ?= $(HOME)/.cache/vizcraft/node
gltf-validator:
	@test -d $(NODE_PREFIX)/node_modules/gltf-validator || { command -v npm >/dev/null 2>&1 \
	  && npm install --prefix $(NODE_PREFIX) --no-audit --no-fund gltf-validator@2.0.0-dev.3.10 >/dev/null 2>&1; } \
	  || echo "could not install gltf-validator: the GLB validation tests will be skipped"

test: $(STAMP) browser gltf-validator
	@# build the body model and shape space caches once, in one process, before the
	@# parallel test workers need them (seconds when cached; ~1.5 min on a fresh machine)
	$(PY) -c "from vizcraft.body.shape_space import shape_space; shape_space()"
	$(PY) -m pytest -q -n 2 --dist loadgroup --timeout=900 --durations=15

bench: $(STAMP)
	$(PY) benchmarks/analysis.py
	$(PY) benchmarks/blend.py
	$(PY) benchmarks/reshape_photo.py
	$(PY) benchmarks/reshape_video.py
	$(PY) benchmarks/warp_occlusion.py
	$(PY) benchmarks/reduced_topology.py
	$(PY) benchmarks/fit_renders.py
	$(PY) benchmarks/materials.py
	$(PY) benchmarks/augment.py
	$(PY) benchmarks/ui.py

# the wheel and sdist (with the body data and the built-in libraries) in dist/
dist: $(STAMP)
	rm -rf dist
	$(PY) -m build --outdir dist .

# the wheel installed into a new venv (torch 2.13.0 CPU first, as `install` does; no editable
# install) and run from a temporary folder outside the checkout: `vizcraft --version`, `vizcraft demo`;
# the folder is removed when all pass and kept for a look when one fails
DIST_TMP ?= $(shell mktemp -d -t vizcraft-dist-XXXXXX)
dist-check: dist
	@set -e; tmp="$(DIST_TMP)"; echo "dist-check in $$tmp"; \
	  $(PYTHON) -m venv "$$tmp/venv" || python3 -m venv "$$tmp/venv"; \
	  "$$tmp/venv/bin/python" -m pip install --disable-pip-version-check -q "torch==2.13.0" 2>&1 | { grep -v "is ignored: it is neither" || true; }; \
	  "$$tmp/venv/bin/python" -m pip install --disable-pip-version-check -q dist/vizcraft-*.whl 2>&1 | { grep -v "is ignored: it is neither" || true; }; \
	  cd "$$tmp"; \
	  "$$tmp/venv/bin/vizcraft" --version; \
	  "$$tmp/venv/bin/python" -c "import vizcraft, pathlib; p = pathlib.Path(vizcraft.__file__); assert 'site-packages' in str(p), p; print('vizcraft from', p.parent)"; \
	  "$$tmp/venv/bin/vizcraft" demo -o "$$tmp/demo"; \
	  rm -rf "$$tmp"; echo "dist-check passed: the wheel installs and runs"

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache dist build
