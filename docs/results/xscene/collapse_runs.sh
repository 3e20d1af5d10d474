#!/bin/bash
# Collapse diagnosis (issue 9): 150-step scratch M8 runs, one change at a time, then the feature spread.
M=work/pairs_xscene/metadata
T=".venv/bin/python -m ca_i2p_core.cli train --config compact --data-root work/pairs_xscene/data --val-every 0 --save-every 50 --num-workers 0 --threads 1 --no-progress --max-steps 150 --epochs 1"
run() { name=$1; shift; [ -f runs/$name/last.pt ] || $T --out runs/$name "$@" > work/$name.log 2>&1; .venv/bin/python tools/feature_spread.py runs/$name >> work/collapse_spread.txt 2>&1; }
run cl_rk_noaug --metadata $M/redkitchen_train.pkl --no-scene-balance --lr 5e-4 --set augment.enabled=false
run cl_rk_aug --metadata $M/redkitchen_train.pkl --no-scene-balance --lr 5e-4
run cl_rkholo_noaug --metadata $M/redkitchen_train.pkl $M/hololens.pkl --lr 5e-4 --set augment.enabled=false
