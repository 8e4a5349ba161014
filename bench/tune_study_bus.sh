#!/bin/sh
# The study's best spec over the CAN bus, in the UML sandbox: `hil compare` of one tuned
# case (fuzzy and classical over vcan0, classical at matched effort in process), once with
# the paper's classical gains and once with the spec's own K(0) as classical (best_k0.toml).
#   bench/tune_study_bus.sh DIR CASE DURATION_S     (DIR: a `hil tune --out`, CASE: a case file)
set -e
cd "$(dirname "$0")/.."
dir=$1; case=$2; dur=$3
.venv/bin/lut-gen build "$dir/best.toml" --kind exact -o "$dir/best.flut"
.venv/bin/lut-gen build "$dir/best_k0.toml" --kind exact -o "$dir/best_k0.flut"
sc="$dir/bus_case.toml"
.venv/bin/python - "$case" "$sc" "$dur" <<'PY'
import sys, tomllib, tomli_w
doc = tomllib.load(open(sys.argv[1], "rb"))
doc.setdefault("run", {})["duration_s"] = float(sys.argv[3])
open(sys.argv[2], "wb").write(tomli_w.dumps(doc).encode())
PY
for which in best best_k0; do
  .venv/bin/hil sandbox -- .venv/bin/hil compare --scenario "$sc" --table "$dir/$which.flut" \
      --spec "$dir/$which.toml" --no-oracle --no-progress --out "$dir/bus_$which" \
      > "$dir/bus_$which.log" 2>&1 &
done
wait
