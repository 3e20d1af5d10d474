# Two commands on a fresh machine: `make test` and `make demo`. Each builds .venv when it is missing.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
SHARED  ?= $(abspath ../shared)
export CA_I2P_SHARED := $(SHARED)

.PHONY: venv test demo clean-venv train-pairs train-compact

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

# The README's main command: the pairs-mode sample bag played to a real localizer process over DDS
# (shipped checkpoint), scored against the bag's ground truth.
DEMO_BAG ?= bags/redkitchen_pairs
demo: $(STAMP)
	mkdir -p work
	$(VPY) -m ca_i2p_core.cli replay $(DEMO_BAG) --json work/demo_replay.json

# Training recipe of the shipped checkpoint (docs/training.md): pairs from redkitchen seq-01,
# train images/fragments from frames 0-599, validation from 600-699 (no frame in both).
# Two stages, as the shipped checkpoint was made: stage 1 on calibration `none` pairs (3,500 steps),
# stage 2 fine-tunes its last.pt on `community` pairs (4,500 steps), the colour model that matches
# the images (docs/results.md). Both stages resume: run the command again after an interrupt.
ABLATION    ?= M8
ablation    := $(shell echo $(ABLATION) | tr A-Z a-z)
PAIRS1      ?= work/pairs_redkitchen
PAIRS       ?= work/pairs_community
RUN1        ?= runs/compact_$(ablation)
RUN         ?= runs/community_$(ablation)
TRAIN_BASE  ?= --val-every 500 --val-pairs 40 --num-workers 0 --threads 1
STAGE1_ARGS ?= --max-steps 3500 --lr 5e-4
TRAIN_ARGS  ?= --max-steps 4500 --lr 3e-4
BUILD_7S    := $(VPY) -m ca_i2p_core.cli build-pairs --dataset 7scenes --root $(SHARED)/data/7scenes \
	--scenes redkitchen --frames-per-fragment 25 --image-stride 5 --quiet
TRAIN       := $(VPY) -m ca_i2p_core.cli train --config compact --ablation $(ABLATION) --resume $(TRAIN_BASE)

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

# Sample bags (bags/README.md): 7-Scenes redkitchen frames 600-699, pairs mode and map mode, with depth,
# calibration `community` (as the shipped checkpoint).
# Deterministic: rebuilding them gives the same bytes. `make demo` and the node tests read them.
.PHONY: bags
BAG_7S := $(VPY) -m ca_i2p_core.cli bag convert --dataset 7scenes --root $(SHARED)/data/7scenes \
	--scene redkitchen --sequence seq-01 --frames 600:700 --calibration community --with-depth --quiet --force

bags: $(STAMP)
	$(BAG_7S) --mode pairs --stride 25 --out bags/redkitchen_pairs
	$(BAG_7S) --mode map --stride 20 --out bags/redkitchen_map
	$(VPY) -m ca_i2p_core.cli bag info bags/redkitchen_pairs
	$(VPY) -m ca_i2p_core.cli bag info bags/redkitchen_map

clean-venv:
	rm -rf $(VENV)
