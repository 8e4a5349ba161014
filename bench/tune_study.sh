#!/bin/sh
# The membership-function study of docs/comparison.md section 3: one `hil tune` search.
#   bench/tune_study.sh SAMPLER BATCH BUDGET      e.g.  tpe 4 1500,  cmaes 14 1500
# (CMA-ES: a batch of its population, 4 + 3 ln 37 = 14.) Resumable: the same command with
# a larger BUDGET continues the search in out/study_SAMPLER.
cd "$(dirname "$0")/.."
exec .venv/bin/hil tune --scenario scenarios/paper_mixed.toml --mc 8 --seed 1 \
  --vary noise.amplitude=0.02:0.08,noise.period=1:4,mismatch.m=0.8:1.2 \
  --objective pos+heading --sampler $1 --batch $2 --budget $3 --workers 0 \
  --fresh 8 --fresh-seed 1001 \
  --holdout scenarios/figure8.toml --holdout scenarios/heading_opp.toml \
  --holdout scenarios/lateral_offset.toml --holdout scenarios/tight_circle.toml \
  --holdout scenarios/faults_demo.toml --holdout scenarios/short_smoke.toml \
  --holdout scenarios/secured_smoke.toml \
  --out out/study_$1
