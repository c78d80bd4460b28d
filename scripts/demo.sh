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

step "7. Fault injection: force the grasper open in 5 demos at 4 strengths (replayed in the simulator),"
step "   learn which violations predict a failure, and let that risk model grade F1's violations"
"$CTX" campaign docs/campaign_demo.toml --out "$OUT/campaign"
"$CTX" evaluate --campaign "$OUT/campaign" --out "$OUT/eval" --no-segmentation > /dev/null
echo "block drops at 1 sd, simulator truth (predicted | false alarm | missed | correct none):"
grep -m2 "^| block drop | 1 sd | sim" "$OUT/eval/results.md" | cut -d'|' -f6-9 \
  | paste -d' ' <(printf '  plain monitor:\n  risk-graded (leave one subject out):\n') -
grep "risk-all-m1.json" "$OUT/eval/results.md"
"$CTX" annotate sample_logs/F1_grasper_open.mcap --model "$(ls "$OUT"/campaign/models/all-*.json)" --margin 1 \
  --risk "$OUT/eval/risk-all-m1.json" --no-vision -o "$OUT/F1_grasper_open.risk.mcap" | grep -E "^risk:|violations:"

step "8. Live: a recorder writes F1 into a growing MCAP at 1 kHz (16 KiB chunk flushes, no footer yet);"
step "   ctxlog monitor --follow prints each alert as its chunk reaches the disk"
rm -f "$OUT/live.mcap" "$OUT/live.annotated.mcap"
"$VENV/bin/python" -m ctxlog.live.recorder sample_logs/F1_grasper_open.mcap "$OUT/live.mcap" --chunk-kib 16 \
  --kinematics-only > "$OUT/recorder.txt" &
REC=$!
while [ ! -e "$OUT/live.mcap" ]; do sleep 0.01; done
"$CTX" monitor "$OUT/live.mcap" --follow --model "$OUT/model.json" --margin 0 --idle-timeout 2 || [ $? -eq 6 ]
wait $REC
"$VENV/bin/python" - <<'PY'
import json
t = json.load(open("sample_logs/F1_grasper_open.truth.json"))
t0 = t["start_ns"]
drop = min(e["start_ns"] for e in t["events"] if e["type"] == "block_dropped_unintended")
print(f"truth: the block falls at {(drop - t0) / 1e9:.3f} s of the recording; the grasper violation above was "
      "known before it (its detection time is the start + the 10 ms persistence)")
PY

printf '\nDone. Open %s/audit/report.html, or the review with: rerun %s/F1_grasper_open.rrd\n' "$OUT" "$OUT"
