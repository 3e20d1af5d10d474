#!/bin/bash
# session 7: recreate the XFeat stage 1 (lost with /work/persist) and the second initialisation (EfficientNet-Lite0)
cd "$(dirname "$0")/../../.."  # the repository root
M=work/pairs_xscene/metadata
T=".venv/bin/python -m ca_i2p_core.cli train --config compact --data-root work/pairs_xscene/data --save-every 100 --num-workers 0 --threads 1 --no-progress --val-every 1000 --val-pairs 20 --val-metadata $M/redkitchen_val.pkl --cross-val-metadata $M/apt0.pkl --metadata $M/redkitchen_train.pkl --no-scene-balance --lr 5e-4 --epochs 10 --resume"
run=$1; shift
exec $T --out runs/$run --max-steps ${STEPS:-6000} "$@" > runs/$run.out 2>&1
