#!/usr/bin/env bash
# The probe of issue 17 (docs/robustness.md): damaged copies of the shipped logs through the command line.
# Usage: bash benchmarks/robustness_probe.sh [CLONE] (default .); writes its damaged logs to a temporary folder.
cd "${1:-.}"
P="$(mktemp -d)"; export P
python - <<'PY'
import sys, numpy as np
sys.path.insert(0, "tests/replay")
from damage import rewrite
import os; src = "recordings/rig-case-1.mcap"; d = os.environ["P"] + "/"
def stuck(t, x): x[:, 3] = 1.234e-4; return x
rewrite(src, d+"stuck.mcap", strain=stuck)
rewrite(src, d+"zero.mcap", strain=lambda t, x: x*0)
rewrite(src, d+"nan.mcap", strain=lambda t, x: x*np.nan)
rewrite(src, d+"speed0.mcap", speed=lambda t, w: w*0)
rewrite(src, d+"speed2.mcap", speed=lambda t, w: w*2)
rewrite(src, d+"ue_as_mm.mcap", strain=lambda t, x: x*1e6)
rewrite(src, d+"mm_as_ue.mcap", units="microstrain")
rewrite("recordings/calibration.mcap", d+"cal-nan.mcap", strain=lambda t, x: x*np.nan)
b = bytearray(open(src,'rb').read()); b[len(b)//3] ^= 0x10; open(d+"flip.mcap",'wb').write(bytes(b))
PY
cp recordings/rig-case-1.mcap $P/in.mcap
run() { echo "\$ flexbearing $*"; flexbearing "$@" > $P/out.txt 2> $P/err.txt; c=$?; grep -v "^flexbearing: WARNING" $P/err.txt | head -2; echo "  -> exit $c"; }
# acc: the RMSE after the burn-in [N, N m] and the warnings of a replay
acc() { echo "\$ flexbearing $* --json"; flexbearing "$@" --json 2>/dev/null | python -c "
import json,sys; d=json.load(sys.stdin); a=d['accuracy']
print('  RMSE', {k:round(v['rmse']) for k,v in a.items()}); print('  warnings', d['warnings'])"; }
run replay $P/in.mcap --out $P/in.mcap
run replay $P/in.mcap --csv $P/in.mcap
run log export $P/in.mcap --topic /shaft --csv $P/in.mcap
run log strip-truth $P/in.mcap $P/in.mcap
run replay $P/in.mcap --out $P/x.mcap --csv $P/x.mcap
sha256sum recordings/rig-case-1.mcap $P/in.mcap | awk '{print "  " $1}' | uniq -c
acc replay recordings/rig-case-1.mcap
acc replay $P/stuck.mcap
acc replay $P/stuck.mcap --estimator mhe
run log info $P/stuck.mcap; grep -A2 "^problems" $P/out.txt
run calibrate $P/cal-nan.mcap --out $P/cal.toml
for k in zero nan ue_as_mm mm_as_ue; do run replay $P/$k.mcap; done
acc replay $P/speed0.mcap
acc replay $P/speed2.mcap
run replay $P/in.mcap --out /tmp
run replay $P/in.mcap --duration inf
run replay $P/in.mcap --duration 0.02 --out $P/e.mcap
run replay $P/flip.mcap
run replay $P/flip.mcap --recover --out $P/f.mcap
echo '$ flexbearing log info LOG | head -1'; flexbearing log info $P/in.mcap | head -1; echo "  -> exit ${PIPESTATUS[0]}"
ls $P | grep -c partial
