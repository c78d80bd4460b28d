"""What the code that wrote a model file reports annotating with it (run with that code, e.g.
``PYTHONPATH=<e864b3f checkout> python write_model_format5_expected.py MODEL SAMPLE_LOGS OUT``):
the summaries, the model's sha256 and the sha256 of every /ctxlog/ channel's messages."""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

import ctxlog
from ctxlog.analysis import annotate_log, load_model

model_path, logs_dir, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
model = load_model(model_path)
res = {"written_by": ctxlog.__file__, "model_sha256": model.sha256, "runs": {}}
with tempfile.TemporaryDirectory() as td:
    for log in ("S3_T1", "F1_grasper_open"):
        dst = Path(td) / f"{log}.mcap"
        s = annotate_log(logs_dir / f"{log}.mcap", dst, model)
        d = json.loads(json.dumps(s.to_dict()))
        for k in ("input", "output"):
            d.pop(k)
        chans = {}
        with open(dst, "rb") as f:
            for _, ch, msg in make_reader(f).iter_messages():
                if ch.topic.startswith("/ctxlog/"):
                    h = chans.setdefault(ch.topic, hashlib.sha256())
                    h.update(msg.log_time.to_bytes(8, "little") + msg.publish_time.to_bytes(8, "little") + msg.data)
        d["channel_sha256"] = {k: v.hexdigest() for k, v in sorted(chans.items())}
        res["runs"][log] = d
out.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
