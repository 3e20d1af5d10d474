#!/bin/bash
# s7_eval.sh CKPT TAG: ca-i2p eval --max-pairs 40 on in-scene, apt0 and hololens; JSON into docs/results/xscene/s7_TAG_*.json
cd "$(dirname "$0")/../../.."  # the repository root
M=work/pairs_xscene/metadata
for set in redkitchen_val apt0 hololens; do
  .venv/bin/python -m ca_i2p_core.cli eval --checkpoint $1 --data-root work/pairs_xscene/data --metadata $M/$set.pkl \
    --max-pairs 40 --threads 1 --no-progress --json docs/results/xscene/s7_$2_$set.json > /tmp/eval7_$2_$set.log 2>&1
done
