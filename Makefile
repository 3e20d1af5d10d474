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

clean-venv:
	rm -rf $(VENV)
