#!/bin/bash
# eval_sets.sh CKPT NAME [SETS...]: ca-i2p eval --max-pairs 40 on each set (default: in-scene, apt0, hololens);
# JSON into docs/results/xscene/NAME_SET.json (the seventh session's files are s7_TAG_SET.json)
cd "$(dirname "$0")/../../.."  # the repository root
M=work/pairs_xscene/metadata
ckpt=$1; name=$2; shift 2
for set in ${@:-redkitchen_val apt0 hololens}; do
  .venv/bin/python -m ca_i2p_core.cli eval --checkpoint "$ckpt" --data-root work/pairs_xscene/data --metadata $M/$set.pkl \
    --max-pairs 40 --threads 1 --no-progress --json docs/results/xscene/${name}_$set.json > /tmp/eval_${name}_$set.log 2>&1 \
    || { echo "eval failed on $set: /tmp/eval_${name}_$set.log"; exit 1; }
done
