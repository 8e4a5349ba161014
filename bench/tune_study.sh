#!/bin/sh
# $1 = sampler, $2 = batch, $3 = budget
cd /work/wt/study
exec .venv/bin/hil tune --scenario scenarios/paper_mixed.toml --mc 8 --seed 1 \
  --vary noise.amplitude=0.02:0.08,noise.period=1:4,mismatch.m=0.8:1.2 \
  --objective pos+heading --sampler $1 --batch $2 --budget $3 --workers 0 \
  --fresh 8 --fresh-seed 1001 \
  --holdout scenarios/figure8.toml --holdout scenarios/heading_opp.toml \
  --holdout scenarios/lateral_offset.toml --holdout scenarios/tight_circle.toml \
  --holdout scenarios/faults_demo.toml --holdout scenarios/short_smoke.toml \
  --holdout scenarios/secured_smoke.toml \
  --out out/study_$1
