#!/usr/bin/env bash
# A robot star_ros was not written for, from scratch: record panda-gym's PandaPush-v3 with
# record.py, train with the trainer's defaults (K by --phases auto), train the ARHMM at the
# same K, score both on the held-out bags, print the table (summary.py).
#   PY=.venv/bin/python examples/panda_push/run.sh OUT [SEED ...]     (default seeds 0 1 2)
# Needs panda-gym (pip install panda-gym==3.0.7 --no-deps: gymnasium and pybullet are
# star_ros's already).
set -euo pipefail
PY=${PY:-python}
here=$(cd "$(dirname "$0")" && pwd)
out=$1; shift
seeds=${*:-0 1 2}
for s in $seeds; do
  d=$out/seed_$s
  [ -d "$d/train" ] || "$PY" "$here/record.py" "$d" "$s"
  "$PY" -m star_ros.nodes.trainer "$d/train" --task "$here/panda_push.yaml" --phases auto \
      --phases-range 1 4 --labels-file "$d/train/labels.csv" --out "$d/star.npz" --quiet > "$d/train.txt"
  K=$("$PY" -c "import sys; from star_ros.model import load_model; print(load_model(sys.argv[1]).n_phases)" "$d/star.npz")
  "$PY" -m star_ros.nodes.trainer "$d/train" --task "$here/panda_push.yaml" --phases "$K" \
      --baseline arhmm --labels-file "$d/train/labels.csv" --out "$d/arhmm.npz" --quiet > /dev/null
  for m in star arhmm; do
    "$PY" -m star_ros.nodes.evaluate --model "$d/$m.npz" --bags "$d/test" \
        --labels-file "$d/test/labels.csv" --dims cube_x,cube_y --json "$d/eval_$m.json" --quiet > /dev/null
  done
done
"$PY" "$here/summary.py" "$out"
