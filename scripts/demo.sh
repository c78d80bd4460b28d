#!/usr/bin/env bash
# `make demo`: the whole ctxlog pipeline on the shipped sample logs (simulated Raven II block
# transfer: 10 fault-free demonstrations from 5 subjects, 3 fault-injected logs).
set -euo pipefail
VENV=${1:-.venv}
OUT=${2:-demo_out}
CTX="$VENV/bin/ctxlog"
rm -rf "$OUT"
mkdir -p "$OUT"
step() { printf '\n\033[1m== %s\033[0m\n' "$*"; }

step "1. What is in a log (channels, rates, gaps, clock, video sync)"
"$CTX" info sample_logs/F1_grasper_open.mcap

step "2. Convert a raw Raven II setup (rostopic CSV + mp4 + frame times) to canonical MCAP"
"$CTX" convert sample_logs/raw/S1_T1.csv -o "$OUT/S1_T1.converted.mcap"

step "3. Learn subtasks, per-subtask constraints and calibrated margins from the 10 fault-free demos"
"$CTX" learn sample_logs/S?_T?.mcap -o "$OUT/model.json"

step "4. Annotate the fault-injected logs: segmentation, violations, video failures, time to react"
for f in sample_logs/F*.mcap; do
  name=$(basename "$f" .mcap)
  "$CTX" annotate "$f" --model "$OUT/model.json" -o "$OUT/$name.annotated.mcap"
done

step "5. Export one annotated log for post-operative review in Rerun"
"$CTX" review "$OUT/F1_grasper_open.annotated.mcap" -o "$OUT/F1_grasper_open.rrd"

step "6. Audit the whole archive (SQLite index, risk-ranked HTML report)"
"$CTX" audit sample_logs --model "$OUT/model.json" --out "$OUT/audit"
step "   ... a second run over the unchanged archive only checks the index"
time "$CTX" -q audit sample_logs --model "$OUT/model.json" --out "$OUT/audit" > /dev/null

printf '\nDone. Open %s/audit/report.html, or the review with: rerun %s/F1_grasper_open.rrd\n' "$OUT" "$OUT"
