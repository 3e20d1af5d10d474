# Two commands on a fresh machine: `make test` and `make demo`. Each builds .venv when it is missing.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
SHARED  ?= $(abspath ../shared)
export CA_I2P_SHARED := $(SHARED)

.PHONY: venv test demo clean-venv

venv: $(STAMP)

$(STAMP): requirements.txt setup.py tools/gen_tf2_msgs.sh
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --disable-pip-version-check -r requirements.txt
	$(VPY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	bash tools/gen_tf2_msgs.sh $(VENV)
	touch $(STAMP)

test: $(STAMP)
	$(VPY) -m pytest -q test

demo: $(STAMP)
	$(VPY) -m ca_i2p_core.cli build-pairs --dataset 7scenes --root $(SHARED)/data/7scenes \
		--scenes redkitchen --frames 0:700 --frames-per-fragment 25 --image-stride 10 --out work/demo_pairs

# Sample bags (bags/README.md): 7-Scenes redkitchen frames 600-699, pairs mode and map mode, with depth.
# Deterministic: rebuilding them gives the same bytes. `make demo` and the node tests read them.
.PHONY: bags
BAG_7S := $(VPY) -m ca_i2p_core.cli bag convert --dataset 7scenes --root $(SHARED)/data/7scenes \
	--scene redkitchen --sequence seq-01 --frames 600:700 --with-depth --quiet --force

bags: $(STAMP)
	$(BAG_7S) --mode pairs --stride 25 --out bags/redkitchen_pairs
	$(BAG_7S) --mode map --stride 20 --out bags/redkitchen_map
	$(VPY) -m ca_i2p_core.cli bag info bags/redkitchen_pairs
	$(VPY) -m ca_i2p_core.cli bag info bags/redkitchen_map

clean-venv:
	rm -rf $(VENV)
