# Two commands on a fresh machine: `make test` and `make demo`. Each builds .venv when it is missing.
# `make lint` (CI runs it before the tests): ruff and mypy, settings in pyproject.toml.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
LINT_STAMP := $(VENV)/.lint-installed
SHARED  ?= $(abspath ../shared)
export CA_I2P_SHARED := $(SHARED)

.PHONY: venv test lint demo clean-venv train-pairs train-compact

venv: $(STAMP)

$(STAMP): requirements.txt requirements-nodeps.txt setup.py tools/gen_tf2_msgs.sh
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --disable-pip-version-check -r requirements.txt
	$(VPY) -m pip install -q --disable-pip-version-check --no-deps -r requirements-nodeps.txt
	$(VPY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	bash tools/gen_tf2_msgs.sh $(VENV)
	touch $(STAMP)

test: $(STAMP)
	$(VPY) -m pytest -q test

# the lint pins go into the same venv, again whenever requirements-lint.txt or the venv changes
$(LINT_STAMP): requirements-lint.txt $(STAMP)
	$(VPY) -m pip install -q --disable-pip-version-check -r requirements-lint.txt
	touch $(LINT_STAMP)

lint: $(STAMP) $(LINT_STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# The README's main command: the map-mode sample bag played to a real localizer process over DDS (shipped
# checkpoint) that localizes against a site map, scored against the bag's ground truth. The site (cloud +
# keyframes) is built once from redkitchen frames 0-599 in ../shared (the bag's frames are 600-699).
# --fast: each image waits for the node's result (on this CPU a registration with both sources takes longer than
# the bag's 0.67 s between images; at --rate 1 the node would drop frames, as a live node drops stale images).
DEMO_BAG  ?= bags/redkitchen_map
DEMO_SITE ?= work/sites/redkitchen
$(DEMO_SITE)/site.yaml: | $(STAMP)
	$(VPY) -m ca_i2p map build --out $(DEMO_SITE) --dataset 7scenes --root $(SHARED)/data/7scenes \
		--scenes redkitchen --calibration community --frames 0:600 --force
demo: $(STAMP) $(DEMO_SITE)/site.yaml
	$(VPY) -m ca_i2p replay $(DEMO_BAG) --map $(DEMO_SITE) --fast --json work/demo_replay.json

# Pairs of three rooms for the cross-scene protocol (docs/training.md): 7-Scenes redkitchen (train 0-499,
# in-scene validation 600-699: a 100-frame gap), HoloLens 2 office (frames layout) and the Structure Sensor
# apartment (frames layout). A run trains on some rooms and is validated on one it never sees.
XS       ?= work/pairs_xscene
XS_META  := $(XS)/metadata
# XS_APPEARANCE=--appearance (with XS=work/pairs_xscene_app): fragments with lifted point descriptors, for
# `make train-xscene XS_ARGS="... --point-appearance"` (docs/training.md, "Point appearance")
XS_APPEARANCE ?=
XS_BUILD := $(VPY) -m ca_i2p build-pairs --quiet --out $(XS) $(XS_APPEARANCE)
XS_7S    := $(XS_BUILD) --dataset 7scenes --root $(SHARED)/data/7scenes --scenes redkitchen --calibration community \
	--frames-per-fragment 25 --image-stride 5

$(XS_META)/redkitchen_train.pkl: | $(STAMP)
	$(XS_7S) --frames 0:500 --name redkitchen_train
$(XS_META)/redkitchen_val.pkl: | $(STAMP)
	$(XS_7S) --frames 600:700 --name redkitchen_val
$(XS_META)/hololens.pkl: | $(STAMP)
	$(XS_BUILD) --dataset frames --root $(SHARED)/data --scenes hololens --frames-per-fragment 3 --image-stride 2 --name hololens
$(XS_META)/apt0.pkl: | $(STAMP)
	$(XS_BUILD) --dataset frames --root $(SHARED)/data --scenes bundlefusion-apt0 --frames-per-fragment 2 \
		--image-stride 2 --name apt0

# ROOM_near: the pairs of a room whose geometry lies within the redkitchen training pairs' (rotation and
# translation of image camera against fragment at most their 90th percentile, overlap at least their 10th;
# `python tools/pair_geometry.py`): the other rooms' pairs are much wider apart, so a cross-scene number
# on all of them mixes a new room with a harder task (docs/results.md, "Cross-scene protocol").
NEAR     := --max-rotation-deg 25 --max-translation-m 1.0 --min-overlap 0.5
$(XS_META)/%_near.pkl: $(XS_META)/%.pkl
	$(VPY) tools/pair_geometry.py $< $(NEAR) --write $@

.PHONY: xscene-pairs train-xscene
xscene-pairs: $(XS_META)/redkitchen_train.pkl $(XS_META)/redkitchen_val.pkl $(XS_META)/hololens.pkl $(XS_META)/apt0.pkl \
	$(XS_META)/hololens_near.pkl $(XS_META)/apt0_near.pkl

# Training recipe (docs/training.md). Stages 1 and 2 made the first shipped checkpoint (redkitchen only):
# stage 1 on calibration `none` pairs, stage 2 fine-tunes its last.pt on `community` pairs. Stage 3
# (`make train-xscene`) fine-tunes stage 2 on redkitchen 0-499 + TRAIN_ROOM, scene-balanced and augmented,
# validated in-scene on redkitchen 600-699 and cross-scene on HELDOUT (which picks best.pt).
# Every stage resumes: run the command again after an interrupt.
ABLATION    ?= M8
ablation    := $(shell echo $(ABLATION) | tr A-Z a-z)
PAIRS1      ?= work/pairs_redkitchen
PAIRS       ?= work/pairs_community
RUN1        ?= runs/compact_$(ablation)
RUN         ?= runs/community_$(ablation)
TRAIN_BASE  ?= --val-every 500 --val-pairs 40 --num-workers 0 --threads 1
STAGE1_ARGS ?= --max-steps 3500 --lr 5e-4
TRAIN_ARGS  ?= --max-steps 4500 --lr 3e-4
BUILD_7S    := $(VPY) -m ca_i2p build-pairs --dataset 7scenes --root $(SHARED)/data/7scenes \
	--scenes redkitchen --frames-per-fragment 25 --image-stride 5 --quiet
TRAIN       := $(VPY) -m ca_i2p train --config compact --ablation $(ABLATION) --resume $(TRAIN_BASE)

$(PAIRS1)/metadata/%.pkl: | $(STAMP)
	$(BUILD_7S) --calibration none --out $(PAIRS1) --name $* --frames $(if $(filter train,$*),0:600,600:700)

$(PAIRS)/metadata/%.pkl: | $(STAMP)
	$(BUILD_7S) --calibration community --out $(PAIRS) --name $* --frames $(if $(filter train,$*),0:600,600:700)

train-pairs: $(PAIRS1)/metadata/train.pkl $(PAIRS1)/metadata/val.pkl $(PAIRS)/metadata/train.pkl \
	$(PAIRS)/metadata/val.pkl

train-compact: $(STAMP) train-pairs
	$(TRAIN) --data-root $(PAIRS1)/data --metadata $(PAIRS1)/metadata/train.pkl \
		--val-metadata $(PAIRS1)/metadata/val.pkl --out $(RUN1) $(STAGE1_ARGS)
	$(TRAIN) --data-root $(PAIRS)/data --metadata $(PAIRS)/metadata/train.pkl \
		--val-metadata $(PAIRS)/metadata/val.pkl --out $(RUN) --init $(RUN1)/last.pt $(TRAIN_ARGS)

TRAIN_ROOM  ?= hololens
HELDOUT     ?= apt0
XS_INIT     ?= $(RUN)/last.pt
XS_RUN      ?= runs/xs_$(ablation)_$(TRAIN_ROOM)
XS_ARGS     ?= --max-steps 2000 --lr 3e-4 $(if $(filter M8,$(ABLATION)),,--init-drop-modules)
train-xscene: $(STAMP) xscene-pairs
	$(TRAIN) --data-root $(XS)/data --metadata $(XS_META)/redkitchen_train.pkl $(XS_META)/$(TRAIN_ROOM).pkl \
		--val-metadata $(XS_META)/redkitchen_val.pkl --cross-val-metadata $(XS_META)/$(HELDOUT).pkl \
		--out $(XS_RUN) --init $(XS_INIT) $(XS_ARGS)

# Sample bags (bags/README.md): 7-Scenes redkitchen frames 600-699, pairs mode and map mode, with depth,
# calibration `community` (as the shipped checkpoint).
# Deterministic: rebuilding them gives the same bytes. `make demo` and the node tests read them.
.PHONY: bags
BAG_7S := $(VPY) -m ca_i2p bag convert --dataset 7scenes --root $(SHARED)/data/7scenes \
	--scene redkitchen --sequence seq-01 --frames 600:700 --calibration community --with-depth --quiet --force

bags: $(STAMP)
	$(BAG_7S) --mode pairs --stride 25 --out bags/redkitchen_pairs
	$(BAG_7S) --mode map --stride 20 --out bags/redkitchen_map
	$(VPY) -m ca_i2p bag info bags/redkitchen_pairs
	$(VPY) -m ca_i2p bag info bags/redkitchen_map

clean-venv:
	rm -rf $(VENV)

# Site maps (docs/site_maps.md, docs/results.md "Site maps"): per room a site built from one part of the
# trajectory (alternate blocks of frames) and a bag of query views from the other blocks, replayed with
# CA-I2P alone (the site's cloud.ply), the appearance source alone and both; globally and from the
# ground-truth initial pose. Writes work/site_eval/<room>_<variant>.json and prints the view distances and
# how well each site's keyframes agree with each other (tools/keyframe_agreement.py), and what of the query views
# the site holds with each replay's rate on them (tools/map_coverage.py).
SE       ?= work/site_eval
SE_7S    := --dataset 7scenes --root $(SHARED)/data/7scenes --calibration community
SE_FR    := --dataset frames --root $(SHARED)/data
SE_SITE_redkitchen   := $(SE_7S) --scenes redkitchen --frames 0:100,200:300,400:500,600:700
SE_QUERY_redkitchen  := $(SE_7S) --scene redkitchen --frames 100:200,300:400,500:600 --stride 10
SE_SITE_hololens     := $(SE_FR) --scenes hololens --frames 0:40,80:120,160:200,240:280,320:360
SE_QUERY_hololens    := $(SE_FR) --scene hololens --frames 40:80,120:160,200:240,280:320,360:400 --stride 6
SE_SITE_apt0         := $(SE_FR) --scenes bundlefusion-apt0 --frames 0:40,80:120,160:200
SE_QUERY_apt0        := $(SE_FR) --scene bundlefusion-apt0 --frames 40:80,120:160,200:219 --stride 3 --frame-rate 1
# far views: a site from the first 250 frames, queries the camera took 0.5-1.5 m from every one of them
SE_SITE_redkitchen_far  := $(SE_7S) --scenes redkitchen --frames 0:250
SE_QUERY_redkitchen_far := $(SE_7S) --scene redkitchen --frames 316:518 --stride 10
SE_ROOMS ?= redkitchen hololens apt0 redkitchen_far
CLOSE := )
.PHONY: site-eval
site-eval: $(STAMP)
	mkdir -p $(SE)
	for room in $(SE_ROOMS); do \
	  case $$room in $(foreach r,$(SE_ROOMS),$(r)$(CLOSE) s="$(SE_SITE_$(r))"; q="$(SE_QUERY_$(r))";;) esac; \
	  $(VPY) -m ca_i2p map build --out $(SE)/site_$$room $$s --force --quiet || exit 1; \
	  $(VPY) -m ca_i2p bag convert $$q --mode map --with-depth --force --quiet --out $(SE)/$${room}_queries || exit 1; \
	  $(VPY) tools/view_distance.py $(SE)/site_$$room $(SE)/$${room}_queries; \
	  $(VPY) tools/keyframe_agreement.py $(SE)/site_$$room; \
	  for prior in no-prior gt; do p=$$( [ $$prior = gt ] && echo "--initial-pose gt" || echo "--no-prior" ); \
	    $(VPY) -m ca_i2p replay $(SE)/$${room}_queries --direct $$p --map $(SE)/site_$$room/cloud.ply --json $(SE)/$${room}_ca_i2p_$$prior.json --plot $(SE)/$${room}_ca_i2p_$$prior.png || exit 1; \
	    for src in appearance fallback both; do \
	      $(VPY) -m ca_i2p replay $(SE)/$${room}_queries --direct $$p --map $(SE)/site_$$room --param site_sources:=$$src --json $(SE)/$${room}_$${src}_$$prior.json --plot $(SE)/$${room}_$${src}_$$prior.png || exit 1; \
	    done; \
	  done; \
	  $(VPY) tools/map_coverage.py $(SE)/site_$$room $(SE)/$${room}_queries \
	    $$(for prior in no-prior gt; do for src in ca_i2p appearance fallback both; do echo $(SE)/$${room}_$${src}_$$prior.json; done; done); \
	done

# tracking with odometry, after site-eval: each room's queries replayed with the first prior from ground truth,
# with gt-drift odometry (the node told its noise; amcl's loose default alphas; without fusing fixes with it),
# without odometry, and against the site's cloud alone (CA-I2P) -> work/site_eval/<room>_tracking_*.json
ODO_AMCL := --param odom_alpha1:=0.2 --param odom_alpha2:=0.2 --param odom_alpha3:=0.2 --param odom_alpha4:=0.2
ODO_RUN   = $(VPY) -m ca_i2p replay $(SE)/$${room}_queries --direct --initial-pose gt
.PHONY: odometry-eval
odometry-eval: $(STAMP)
	for room in $(SE_ROOMS); do \
	  test -d $(SE)/site_$$room || { echo "run make site-eval first"; exit 1; }; \
	  $(ODO_RUN) --map $(SE)/site_$$room --odometry gt-drift --json $(SE)/$${room}_tracking_odometry.json || exit 1; \
	  $(ODO_RUN) --map $(SE)/site_$$room --odometry gt-drift $(ODO_AMCL) --json $(SE)/$${room}_tracking_odometry_amcl.json || exit 1; \
	  $(ODO_RUN) --map $(SE)/site_$$room --odometry gt-drift --param odometry_fusion:=false \
	    --json $(SE)/$${room}_tracking_odometry_nofusion.json || exit 1; \
	  $(ODO_RUN) --map $(SE)/site_$$room --json $(SE)/$${room}_tracking_time.json || exit 1; \
	  $(ODO_RUN) --map $(SE)/site_$$room/cloud.ply --odometry gt-drift --json $(SE)/$${room}_tracking_cloud_odometry.json || exit 1; \
	  $(ODO_RUN) --map $(SE)/site_$$room/cloud.ply --json $(SE)/$${room}_tracking_cloud_time.json || exit 1; \
	done

# Figures and checks from tools/ (tools/README.md): the import graph and the novel-view augmentation figure
# (docs/figures/), and which colour model fits 7-Scenes (docs/results.md "Calibration").
.PHONY: figures calibration-check
figures: $(STAMP)
	$(VPY) tools/import_graph.py docs/figures/import_graph.png
	$(VPY) tools/novel_view_figure.py $(SHARED)/data docs/figures/novel_views.png
calibration-check: $(STAMP)
	$(VPY) tools/check_calibration.py --root $(SHARED)/data/7scenes --scene redkitchen
