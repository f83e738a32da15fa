# deocclude — the pipeline under make.
#
#   make demo                      generate the demo port, run every stage, write the report
#   make demo-port2                the same on a second port (another seed, layout and sun)
#   make all MESH=map.glb OUT=dir  run every stage on your own mesh
#   make test                      the test suite (installs what it needs under this folder)
#   make bench                     benchmarks, side by side with the peers where installed
#   make bench-decode              glTF decode time and memory against gltf-transform
#   make sharded MESH=map.glb REGIONS=2x2   the map cut into regions, run by Snakemake, assembled
#   make test-slurm                the sharded run through a one-node Slurm on localhost
#
# Every stage's target is the manifest it writes, so a second `make` does nothing and
# touching the masks re-runs only inpaint and later stages. Swap a stage for any tool that
# honours docs/artefacts.md with a variable, e.g.
#   make demo INPAINT='python3 examples/opencv_inpaint.py'

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:
.SUFFIXES:
MAKEFLAGS += --no-builtin-rules --warn-undefined-variables

CARGO   ?= cargo
PROFILE ?= release
PYTHON  ?= python3

ifeq ($(PROFILE),release)
CARGO_PROFILE_FLAG := --release
else
CARGO_PROFILE_FLAG := --profile $(PROFILE)
endif
ifeq ($(PROFILE),dev)
BIN := target/debug
else
BIN := target/$(PROFILE)
endif

# The command each stage rule runs: replace any of them with an external tool.
BEV_RENDER   ?= $(BIN)/bev-render
SEGMENT      ?= $(BIN)/segment
INPAINT      ?= $(BIN)/inpaint
REMESH       ?= $(BIN)/remesh
TEXTURE_BAKE ?= $(BIN)/texture-bake
GEN_SCENE    ?= $(BIN)/gen-scene

# Stage flags. Empty means the stage's own default.
GSD            ?=
PATCH_SIZE     ?=
OVERLAP        ?=
BOUNDS         ?=
UP             ?=
JOBS           ?=
BACKEND        ?=
MODEL          ?=
DILATE         ?=
MIN_HEIGHT     ?=
COLOR_METHOD   ?=
HEIGHT_METHOD  ?=
MERGE_DISTANCE ?=
GUTTER         ?=
FEATHER        ?=
QUIET          ?=
BEV_FLAGS      ?=
SEGMENT_FLAGS  ?=
INPAINT_FLAGS  ?=
REMESH_FLAGS   ?=
BAKE_FLAGS     ?=
# Extra prerequisites of the segment rule, e.g. the drawings an external segmenter reads.
SEGMENT_DEPS   ?=

opt = $(if $(strip $(2)),$(1) $(strip $(2)))
COMMON_FLAGS = $(call opt,--jobs,$(JOBS)) $(if $(QUIET),--quiet)
BEV_ARGS     = $(call opt,--gsd,$(GSD)) $(call opt,--patch-size,$(PATCH_SIZE)) \
                $(call opt,--overlap,$(OVERLAP)) $(call opt,--bounds,$(BOUNDS)) \
                $(call opt,--up,$(UP)) $(COMMON_FLAGS) $(BEV_FLAGS)
SEGMENT_ARGS = $(call opt,--backend,$(BACKEND)) $(call opt,--model,$(MODEL)) \
                $(call opt,--dilate,$(DILATE)) $(call opt,--min-height,$(MIN_HEIGHT)) \
                $(COMMON_FLAGS) $(SEGMENT_FLAGS)
INPAINT_ARGS = $(call opt,--color-method,$(COLOR_METHOD)) \
                $(call opt,--height-method,$(HEIGHT_METHOD)) $(COMMON_FLAGS) $(INPAINT_FLAGS)
REMESH_ARGS  = $(call opt,--merge-distance,$(MERGE_DISTANCE)) $(call opt,--up,$(UP)) \
                $(COMMON_FLAGS) $(REMESH_FLAGS)
BAKE_ARGS    = $(call opt,--gutter,$(GUTTER)) $(call opt,--feather,$(FEATHER)) \
                $(COMMON_FLAGS) $(BAKE_FLAGS)

# ONNX Runtime comes from PyPI's wheel (no download at build or run time beyond PyPI).
ORT_VERSION := 1.31.1
ORT_LIB     := $(CURDIR)/.ort/onnxruntime/capi/libonnxruntime.so.$(ORT_VERSION)
export ORT_DYLIB_PATH ?= $(ORT_LIB)
VENV := $(CURDIR)/.venv
export DEOCCLUDE_PYTHON ?= $(VENV)/bin/python
export GLTF_VALIDATOR_DIR ?= $(CURDIR)/tools
REPORT ?= $(BIN)/report

.PHONY: help build all demo demo-port2 demo-autzen view test test-skips setup ort venv node bench \
        bench-deps bench-pipeline bench-decode lint fmt clean-demo

help:
	@sed -n '2,15p' Makefile | sed 's/^# \{0,1\}//'

# Cargo decides what is stale; as an order-only prerequisite this never makes a stage
# output out of date by itself.
build:
	$(CARGO) build $(CARGO_PROFILE_FLAG) --workspace --bins

# ---------------------------------------------------------------------------------------
# The pipeline on any mesh: make all MESH=map.glb OUT=dir
OUT  ?= out/run
MESH ?=

define pipeline
# $(1) = output folder, $(2) = input mesh
$(1)/scene/manifest.json: $(2) | build
	$$(BEV_RENDER) --mesh $(2) --out $(1)/scene $$(BEV_ARGS)

$(1)/masks/manifest.json: $(1)/scene/manifest.json $$(SEGMENT_DEPS) | build
	$$(SEGMENT) --scene $(1)/scene --out $(1)/masks $$(SEGMENT_ARGS)

$(1)/inpainted/manifest.json: $(1)/scene/manifest.json $(1)/masks/manifest.json \
                              $$(wildcard $(1)/masks/*.png) | build
	$$(INPAINT) --scene $(1)/scene --masks $(1)/masks --out $(1)/inpainted $$(INPAINT_ARGS) \
	    $$(if $$(wildcard $(1)/truth/manifest.json),--truth $(1)/truth)

$(1)/remeshed.glb: $(2) $(1)/scene/manifest.json $(1)/masks/manifest.json \
                   $(1)/inpainted/manifest.json | build
	$$(REMESH) --mesh $(2) --scene $(1)/scene --masks $(1)/masks \
	    --inpainted $(1)/inpainted --out $$@ $$(REMESH_ARGS)

$(1)/after/manifest.json: $(1)/baked.glb $(1)/scene/manifest.json | build
	$$(BEV_RENDER) --mesh $(1)/baked.glb --like $(1)/scene --out $(1)/after $$(COMMON_FLAGS)

$(1)/report/index.html: $(1)/after/manifest.json $(1)/remeshed.glb $(1)/masks/manifest.json \
                        $(1)/inpainted/manifest.json | build
	$$(REPORT) --run $(1) --mesh $(2) > /dev/null

$(1)/baked.glb: $(1)/remeshed.glb $(1)/scene/manifest.json $(1)/masks/manifest.json \
                $(1)/inpainted/manifest.json | build
	$$(TEXTURE_BAKE) --mesh $(1)/remeshed.glb --scene $(1)/scene --masks $(1)/masks \
	    --inpainted $(1)/inpainted --out $$@ $$(BAKE_ARGS)
endef

ifneq ($(strip $(MESH)),)
$(eval $(call pipeline,$(OUT),$(MESH)))
all: $(OUT)/baked.glb $(OUT)/report/index.html
	@echo "deocclude: results in $(OUT)/ (remeshed.glb, baked.glb, scene/, masks/, inpainted/)" >&2
	@echo "  pictures and metrics: $(OUT)/report/index.html" >&2
else
all:
	@echo "usage: make all MESH=path/to/map.glb OUT=dir" >&2; exit 2
endif

# ---------------------------------------------------------------------------------------
# The demo: a generated port with known ground truth.
DEMO        := out/demo
DEMO_PRESET ?= demo
DEMO_MESH   := $(DEMO)/input/port.glb
DEMO_CLEAN  := $(DEMO)/input/port-clean.glb

$(DEMO)/input/port.json: | build
	$(GEN_SCENE) --out $(DEMO)/input --preset $(DEMO_PRESET)
$(DEMO_MESH) $(DEMO_CLEAN): $(DEMO)/input/port.json ;

# Truth: the clean mesh rendered with the same flags, plus the generator's occluder and
# shadow masks on the same patches.
$(DEMO)/truth/manifest.json: $(DEMO_CLEAN) $(DEMO)/scene/manifest.json | build
	$(BEV_RENDER) --mesh $(DEMO_CLEAN) --like $(DEMO)/scene --out $(DEMO)/truth $(COMMON_FLAGS)
$(DEMO)/truth-masks/manifest.json: $(DEMO)/input/port.json $(DEMO)/scene/manifest.json | build
	$(GEN_SCENE) truth-masks --port $(DEMO)/input/port.json --scene $(DEMO)/scene \
	    --out $(DEMO)/truth-masks

# The peer the report compares the color fill with: OpenCV Telea, as an external inpainter.
$(DEMO)/telea/manifest.json: $(DEMO)/scene/manifest.json $(DEMO)/masks/manifest.json | venv
	$(DEOCCLUDE_PYTHON) examples/opencv_inpaint.py --scene $(DEMO)/scene --masks $(DEMO)/masks \
	    --out $(DEMO)/telea

ifeq ($(strip $(MESH)),)
# No quality flags: inpaint's defaults find the quay walls under berthed vessels by
# themselves (docs/inpaint.md, "Built steps"), as they do for `make all MESH=...`.
$(eval $(call pipeline,$(DEMO),$(DEMO_MESH)))
endif
$(DEMO)/inpainted/manifest.json: $(DEMO)/truth/manifest.json
$(DEMO)/report/index.html: $(DEMO)/truth-masks/manifest.json $(DEMO)/telea/manifest.json

demo: $(DEMO)/baked.glb $(DEMO)/report/index.html
	@echo "deocclude demo: results in $(DEMO)/" >&2
	@echo "  cleaned mesh:  $(DEMO)/remeshed.glb (TEXCOORD_1 atlas), $(DEMO)/baked.glb (rebaked texture)" >&2
	@echo "  intermediates: $(DEMO)/scene, $(DEMO)/masks, $(DEMO)/inpainted (metrics.json)" >&2
	@echo "  pictures and scores against the ground truth: $(DEMO)/report/index.html" >&2
	@echo "  look at it in 3D: make view" >&2

# Before/after in a browser: make view [BEFORE=a.glb AFTER=b.glb]
BEFORE ?= $(DEMO_MESH)
AFTER  ?= $(DEMO)/baked.glb
VIEWER_PORT ?= 0
view: viewer/node_modules/.package-lock.json
	node viewer/serve.mjs --before $(BEFORE) --after $(AFTER) --port $(VIEWER_PORT)
viewer/node_modules/.package-lock.json: viewer/package.json viewer/package-lock.json
	PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 npm ci --prefix viewer --no-audit --no-fund
	touch $@

# The second generated port (another seed, layout and sun): make demo-port2 → out/port2/.
demo-port2:
	$(MAKE) demo DEMO=out/port2 DEMO_PRESET=port2

AUTZEN := ../shared/data/autzen-lot-north/lot-north-textured.glb
demo-autzen:
	@test -f $(AUTZEN) || { echo "demo-autzen: $(AUTZEN) not found" >&2; exit 2; }
	$(MAKE) all MESH=$(AUTZEN) OUT=out/autzen

clean-demo:
	rm -rf out/demo out/autzen

# ---------------------------------------------------------------------------------------
# Tests: everything they need is installed under this folder.
setup: ort venv node viewer/node_modules/.package-lock.json

ort: $(ORT_LIB)
$(ORT_LIB):
	$(PYTHON) -m pip install --quiet --disable-pip-version-check --no-deps \
	    --target .ort onnxruntime==$(ORT_VERSION)
	test -f $@

venv: $(VENV)/.installed
$(VENV)/.installed: requirements-test.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements-test.txt
	touch $@

node: tools/node_modules/.package-lock.json
tools/node_modules/.package-lock.json: tools/package.json tools/package-lock.json
	npm ci --prefix tools --no-audit --no-fund
	touch $@

# Every test that cannot run (a tool or ../shared/data missing) appends a line to
# $(SKIP_LOG) (deocclude::testkit::skip); the summary at the end lists them, so a skip is
# never counted as a pass in silence. DEOCCLUDE_REQUIRE_ALL=1 (as .ci/run sets) makes each
# skip a failure instead.
SKIP_LOG ?= $(CURDIR)/target/test-skips.txt
SKIP_SUMMARY = if [ -s $(SKIP_LOG) ]; then \
	    n=$$(sed 's/: .*//' $(SKIP_LOG) | sort -u | wc -l); \
	    echo "make test: $$n tests skipped:"; sort -u $(SKIP_LOG) | sed 's/^/  /'; \
	else echo "make test: no test skipped"; fi
test: setup
	$(CARGO) build --workspace --bins
	@mkdir -p $(dir $(SKIP_LOG)) && : > $(SKIP_LOG)
	@status=0; \
	DEOCCLUDE_SKIP_LOG=$(SKIP_LOG) $(CARGO) test --workspace --no-fail-fast || status=$$?; \
	if [ $$status = 0 ]; then $(DEOCCLUDE_PYTHON) examples/selfcheck.py || status=$$?; fi; \
	$(SKIP_SUMMARY); \
	exit $$status

# What the last `make test` skipped, and why (one line per test).
test-skips:
	@$(SKIP_SUMMARY)

lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

# ---------------------------------------------------------------------------------------
# Sharded (docs/scale.md): the map cut into regions with halos (bev-render --regions), each
# region's stages independent jobs run by Snakemake (workflow/Snakefile) with the same stage
# commands and flag variables as above. SM_PROFILE=local|slurm|kubernetes
# (workflow/profiles/). `make all` stays the one-machine entry point.
SHARDED_OUT ?= out/sharded
REGIONS     ?= 2x2
SM_PROFILE  ?= local
SNAKEMAKE   ?= $(VENV)/bin/snakemake
LARGEST_COMPONENT ?=
SUN         ?=
SM_VARS = BEV_RENDER SEGMENT INPAINT REMESH TEXTURE_BAKE GSD PATCH_SIZE OVERLAP UP BACKEND \
          MODEL DILATE MIN_HEIGHT COLOR_METHOD HEIGHT_METHOD MERGE_DISTANCE GUTTER FEATHER QUIET \
          BEV_FLAGS SEGMENT_FLAGS INPAINT_FLAGS REMESH_FLAGS BAKE_FLAGS LARGEST_COMPONENT SUN
SM_CONFIG = $(foreach v,$(SM_VARS),$(if $(strip $($(v))),'$(v)=$(strip $($(v)))'))
sharded: venv build
	@test -n "$(MESH)" || { echo "usage: make sharded MESH=path/to/map.glb [REGIONS=2x2 SHARDED_OUT=dir SM_PROFILE=local]" >&2; exit 2; }
	$(SNAKEMAKE) -s workflow/Snakefile --profile workflow/profiles/$(SM_PROFILE) \
	    --config MESH=$(MESH) OUT=$(SHARDED_OUT) REGIONS=$(REGIONS) $(SM_CONFIG)

# A one-node Slurm cluster on localhost (as root; installs slurm-wlm and munge), the sharded
# workflow through workflow/profiles/slurm on the generated 60 × 40 test port in 2 × 2
# regions, its result compared with a local run byte for byte, the cluster stopped
# (docs/scale.md). A scheduler test: the halo is smaller than the port's largest masked
# area (that is the equality test's subject, tests/tests/it/regions.rs).
SLURM_OUT ?= out/test-slurm
test-slurm: venv build
	rm -rf $(SLURM_OUT)
	$(GEN_SCENE) --preset test --out $(SLURM_OUT)/input --quiet
	SNAKEMAKE=$(SNAKEMAKE) workflow/slurm-localhost.sh $(SLURM_OUT)/input/port.glb $(SLURM_OUT) \
	    REGIONS=2x2 GSD=0.1 PATCH_SIZE=256 LARGEST_COMPONENT=10 'BIN=$(BIN)'
.PHONY: sharded test-slurm

# ---------------------------------------------------------------------------------------
# Benchmarks (release). Peers run with $(DEOCCLUDE_PYTHON) when `make bench-deps` installed them.
bench-deps: venv
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r bench/requirements.txt

bench: ort
	$(CARGO) bench --workspace

# Our glTF reader against gltf-transform on the test port's Draco/meshopt/quantize variants
# (docs/3d-tiles.md); fails when we are more than 2x slower on any file.
bench-decode: node
	$(CARGO) build --release -p deocclude --example read_mesh
	$(CARGO) build -p deocclude-tests --bin gen-scene
	$(PYTHON) bench/decode.py --reader target/release/examples/read_mesh \
	  --gen-scene target/debug/gen-scene --max-ratio 2

bench-pipeline:
	$(CARGO) build --release --workspace --bins
	$(PYTHON) bench/pipeline.py --bin target/release

# ---------------------------------------------------------------------------------------
# 3D Tiles (docs/3d-tiles.md): the demo port as a tileset, cleaned by the pipeline, shown in
# CesiumJS on localhost (`make view-tiles`; TILESET= any tileset.json).
TILES_OUT ?= out/tiles-demo
TILESET ?= $(TILES_OUT)/baked-tiles/tileset.json
TILES_STAGES = --scene $(TILES_OUT)/scene --masks $(TILES_OUT)/masks --inpainted $(TILES_OUT)/inpainted

$(TILES_OUT)/tiles/tileset.json: | build
	$(GEN_SCENE) tileset --out $(TILES_OUT)/tiles
$(TILES_OUT)/scene/manifest.json: $(TILES_OUT)/tiles/tileset.json | build
	$(BEV_RENDER) --mesh $< --out $(TILES_OUT)/scene $(BEV_ARGS) $(COMMON_FLAGS)
$(TILES_OUT)/masks/manifest.json: $(TILES_OUT)/scene/manifest.json | build
	$(SEGMENT) --scene $(TILES_OUT)/scene --out $(TILES_OUT)/masks $(SEGMENT_ARGS)
$(TILES_OUT)/inpainted/manifest.json: $(TILES_OUT)/masks/manifest.json | build
	$(INPAINT) --scene $(TILES_OUT)/scene --masks $(TILES_OUT)/masks --out $(TILES_OUT)/inpainted \
	    $(INPAINT_ARGS)
$(TILES_OUT)/remeshed-tiles/tileset.json: $(TILES_OUT)/inpainted/manifest.json | build
	$(REMESH) --mesh $(TILES_OUT)/tiles/tileset.json $(TILES_STAGES) --out $(TILES_OUT)/remeshed-tiles \
	    $(REMESH_ARGS)
$(TILES_OUT)/baked-tiles/tileset.json: $(TILES_OUT)/remeshed-tiles/tileset.json | build
	$(TEXTURE_BAKE) --mesh $< $(TILES_STAGES) --out $(TILES_OUT)/baked-tiles $(BAKE_ARGS)
$(TILES_OUT)/validate.json: $(TILES_OUT)/baked-tiles/tileset.json | node
	node tools/validate-tileset.mjs $< > $@

tiles-demo: $(TILES_OUT)/validate.json
	@echo "tiles-demo: cleaned tileset $(TILES_OUT)/baked-tiles/tileset.json (checks: $<; make view-tiles)" >&2
view-tiles: node
	node viewer/cesium/serve-tiles.mjs --tileset $(TILESET) --port $(VIEWER_PORT)
.PHONY: tiles-demo view-tiles

# ---------------------------------------------------------------------------------------
# The GeoTIFF path (docs/geotiff.md): a DSM (+ orthophoto) through every stage, written
# back as GeoTIFFs that GDAL/QGIS open in place. Default: the Autzen parking lot.
#   make demo-dsm [DSM=dsm.tif ORTHO=ortho.tif DSM_OUT=dir DSM_BEV_FLAGS=...]
DSM_DIR       ?= ../shared/data/autzen-lot-north
DSM           ?= $(DSM_DIR)/dsm.tif
ORTHO         ?= $(DSM_DIR)/ortho-naip-1ft.tif
DSM_OUT       ?= out/autzen-dsm
DSM_BEV_FLAGS ?= --patch-size 512 $(if $(wildcard $(DSM_DIR)/autzen-srs.wkt),--crs-wkt $(DSM_DIR)/autzen-srs.wkt)
DSM_STAGES     = --scene $(DSM_OUT)/scene --masks $(DSM_OUT)/masks --inpainted $(DSM_OUT)/inpainted

$(DSM_OUT)/scene/manifest.json: $(wildcard $(DSM) $(ORTHO)) | build
	@test -f $(DSM) || { echo "demo-dsm: $(DSM) not found" >&2; exit 2; }
	$(BEV_RENDER) --dsm $(DSM) $(if $(ORTHO),--ortho $(ORTHO)) --out $(DSM_OUT)/scene \
	    $(DSM_BEV_FLAGS) $(COMMON_FLAGS)
$(DSM_OUT)/masks/manifest.json: $(DSM_OUT)/scene/manifest.json | build
	$(SEGMENT) --scene $(DSM_OUT)/scene --out $(DSM_OUT)/masks $(SEGMENT_ARGS)
$(DSM_OUT)/inpainted/manifest.json: $(DSM_OUT)/scene/manifest.json \
                                    $(DSM_OUT)/masks/manifest.json | build
	$(INPAINT) --scene $(DSM_OUT)/scene --masks $(DSM_OUT)/masks --out $(DSM_OUT)/inpainted \
	    $(INPAINT_ARGS)
$(DSM_OUT)/cleaned-dsm.tif: $(DSM_OUT)/inpainted/manifest.json | build
	$(REMESH) --dsm $(DSM) $(DSM_STAGES) --out $@ $(COMMON_FLAGS)
$(DSM_OUT)/cleaned-ortho.tif: $(DSM_OUT)/inpainted/manifest.json | build
	$(TEXTURE_BAKE) --ortho $(ORTHO) $(DSM_STAGES) --out $@ \
	    $(call opt,--feather,$(FEATHER)) $(COMMON_FLAGS)

demo-dsm: $(DSM_OUT)/cleaned-dsm.tif $(if $(ORTHO),$(DSM_OUT)/cleaned-ortho.tif)
	@echo "demo-dsm: $(DSM_OUT)/cleaned-dsm.tif$(if $(ORTHO), and cleaned-ortho.tif) (reports: .json beside them)" >&2
.PHONY: demo-dsm

# ---------------------------------------------------------------------------------------
# Fuzzing (issue 9; not in CI): each cargo-fuzz target in fuzz/ for FUZZ_SECONDS, one job,
# starting from fuzz/seeds/<target> plus what earlier runs found (fuzz/corpus/<target>).
# Needs the nightly toolchain and `cargo install cargo-fuzz`; crashes land in
# fuzz/artifacts/<target>/.
FUZZ_SECONDS ?= 600
FUZZ_TARGETS ?= manifest gltf obj
.PHONY: fuzz
fuzz:
	cd fuzz && for t in $(FUZZ_TARGETS); do \
	    mkdir -p corpus/$$t && \
	    cargo +nightly fuzz run -O $$t corpus/$$t seeds/$$t -- \
	        -max_total_time=$(FUZZ_SECONDS) -max_len=65536 -print_final_stats=1 || exit 1; \
	done
