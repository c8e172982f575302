# The two commands on a fresh machine: `make test` and `make serve`.
# `make install` is idempotent: system packages only when missing, pip only when pyproject changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# Extras for a developer machine and CI. The server image installs none of these (no torch).
EXTRAS ?= train,export,dev
comma  := ,
STAMP  := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))

# `make serve`: set everything up, then serve avatars/ (the default avatar) on HOST:PORT.
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: install system-packages test test-packages landmarks-env lint audit soak fuzz-long ramp image \
	schemathesis-long serve bench-server head render-head bench-raster face bench-face animation \
	bench-animation renderer bench-renderer avatar bench clean

install: system-packages $(STAMP)

system-packages:
	@scripts/install_system_packages.sh apt-packages.txt

$(STAMP): pyproject.toml clients/pipecat/pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@# torch first, pinned: it comes from the CPU wheel on disk; a bare requirement pulls CUDA.
	@case ",$(EXTRAS)," in *,train,*) $(BIN)/pip install -q torch==2.13.0 ;; esac
	$(BIN)/pip install -q -e '.[$(EXTRAS)]'
	@# the pipecat service is its own package (clients/pipecat); developers and CI test it
	@case ",$(EXTRAS)," in *,dev,*) $(BIN)/pip install -q -e clients/pipecat ;; esac
	@rm -f $(VENV)/.installed-*
	@touch $@

test: install test-packages landmarks-env
	$(BIN)/python -m pytest

# The face-landmark tool's own venv (MediaPipe 0.10.21 needs protobuf < 5; docs/capture.md).
LM_VENV := .venv-landmarks
LM_STAMP := $(LM_VENV)/.installed
landmarks-env: $(LM_STAMP)
$(LM_STAMP): tools/landmarks/requirements.txt tools/landmarks/mediapipe.txt
	@test -x $(LM_VENV)/bin/python || $(PYTHON) -m venv $(LM_VENV)
	$(LM_VENV)/bin/pip install -q -r tools/landmarks/requirements.txt
	$(LM_VENV)/bin/pip install -q --no-deps -r tools/landmarks/mediapipe.txt
	@touch $@

# chromium for the browser test: only for tests, so not in apt-packages.txt (the images' list).
test-packages:
	@scripts/install_system_packages.sh apt-packages-test.txt

serve: install
	@echo "serving avatars/: the web page at http://$(HOST):$(PORT)/ , API docs at http://$(HOST):$(PORT)/docs"
	$(BIN)/avatar serve --host $(HOST) --port $(PORT)

# The server under 1, 2 and 4 concurrent sessions (docs/server.md, ~2 min).
bench-server: install
	cd benchmarks && ../$(BIN)/python bench_server.py

lint: install
	$(BIN)/ruff check .

# Known vulnerabilities in the pinned runtime set (pip-audit) and medium/high code findings
# (bandit): scripts/audit.py; it exits 2 where no vulnerability service is reachable.
audit: install
	@$(BIN)/pip install -q "pip-audit>=2.7" "bandit>=1.7"
	$(BIN)/python scripts/audit.py

# The long tier of docs/reliability.md (by hand, on a quiet machine; figures in that page).
soak: install
	$(BIN)/python benchmarks/soak.py --minutes 30 --users 8 --live 2 \
		--json runs/soak/soak.json --plot docs/reliability/soak.png
fuzz-long: install
	$(BIN)/python benchmarks/fuzz_long.py --minutes 10 --json runs/fuzz-long.json
ramp: install
	$(BIN)/python benchmarks/capacity_ramp.py --max 6 --step 15 --json runs/ramp.json
# The server image built with podman and run, then compose's server and nginx (root; docs/deploy.md)
image: install
	scripts/image_build.sh && scripts/compose_check.sh
schemathesis-long: install
	AVATAR_FUZZ_EXAMPLES=500 $(BIN)/python -m pytest tests/server/test_fuzz.py -s -p no:randomly \
		--timeout 3600

# Rebuild the procedural head files and the pictures of it in docs/.
render-head: install
	$(BIN)/avatar render-head --out docs/head

bench-raster: install
	$(BIN)/python benchmarks/bench_raster.py

# The face model of the default avatar (docs/face.md): dataset (if missing), train or resume,
# evaluate and write artifacts/face + docs/face, export the decoders with parity checks.
DATA     ?= runs/synth-cpu
FACE_RUN ?= runs/face-cpu
face: install
	@test -f $(DATA)/dataset.json || $(BIN)/avatar synth --config cpu --out $(DATA)
	$(BIN)/avatar train-face --data $(DATA) --out $(FACE_RUN) --config cpu
	$(BIN)/avatar face-artifacts --data $(DATA) --run $(FACE_RUN) --out artifacts/face --docs docs/face
	$(BIN)/python -m exporters face --artifacts artifacts/face --out $(FACE_RUN)/onnx

bench-face: install
	$(BIN)/python benchmarks/bench_face.py

# The animation model of the default avatar (docs/animation.md): extra performances, the main
# run, the no-style ablation from the main run's priors, then evaluation and artifacts/animation.
# Each step resumes or is skipped when done.
PERF      ?= runs/perf-2027-48.npz
PERF_TAKES ?= 48
ANIM_RUN  ?= runs/anim-cpu-v4
ABLATION  ?= runs/anim-cpu-v4-nostyle
animation: install
	@test -f $(PERF) || $(BIN)/avatar perform --takes $(PERF_TAKES) --out $(PERF)
	$(BIN)/avatar train-animation --out $(ANIM_RUN) --extra $(PERF)
	@mkdir -p $(ABLATION) && test -f $(ABLATION)/priors.json || cp $(ANIM_RUN)/priors.* $(ABLATION)/
	$(BIN)/avatar train-animation --out $(ABLATION) --extra $(PERF) --no-style
	@test -f $(DATA)/dataset.json || $(BIN)/avatar synth --config cpu --out $(DATA)
	$(BIN)/avatar animation-artifacts --run $(ANIM_RUN) --ablation $(ABLATION) --data $(DATA) \
		--extra $(PERF) --out artifacts/animation --docs docs/animation

bench-animation: install
	$(BIN)/python benchmarks/bench_animation.py

# The neural renderer of the default avatar (docs/renderer.md): I_orig of every captured frame
# from the face artifacts, the main run, the paper's two ablations with the same budget, then
# evaluation and artifacts/renderer. Each run resumes or is skipped when done.
PAIRS        ?= runs/render-pairs
RENDER_RUN   ?= runs/render-cpu
RENDER_ABL   ?= $(RENDER_RUN)
renderer: install
	@test -f $(DATA)/dataset.json || $(BIN)/avatar synth --config cpu --out $(DATA)
	@test -f $(PAIRS)/pairs.json || $(BIN)/avatar render-pairs --data $(DATA) --out $(PAIRS)
	$(BIN)/avatar train-renderer --data $(DATA) --pairs $(PAIRS) --out $(RENDER_RUN)
	$(BIN)/avatar train-renderer --data $(DATA) --pairs $(PAIRS) --out $(RENDER_ABL)-nomask \
		--ablation no-mask-reg
	$(BIN)/avatar train-renderer --data $(DATA) --pairs $(PAIRS) --out $(RENDER_ABL)-direct \
		--ablation direct
	$(BIN)/avatar renderer-artifacts --data $(DATA) --pairs $(PAIRS) --run $(RENDER_RUN) \
		--ablation no-mask-reg=$(RENDER_ABL)-nomask --ablation direct=$(RENDER_ABL)-direct \
		--out artifacts/renderer --docs docs/renderer

# The default avatar bundle (docs/runtime.md): export every model of artifacts/ with parity
# checks, the motion bank and the style map, prove it renders, replace avatars/default (15 s).
avatar: install
	$(BIN)/avatar export --out avatars/default

# The runtime benchmark with the paper-profile reference path (docs/performance.md, ~2.5 min).
REFERENCE ?= runs/reference/renderer_unet_paper.onnx
bench: install
	@test -f $(REFERENCE) || $(BIN)/python -m exporters reference-unet --out $(REFERENCE)
	$(BIN)/avatar bench --reference $(REFERENCE) --markdown runs/performance-table.md

bench-renderer: install
	$(BIN)/python benchmarks/bench_renderer.py --data $(DATA) --pairs $(PAIRS) \
		--json artifacts/renderer/speed.json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
