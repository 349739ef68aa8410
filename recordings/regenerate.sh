#!/usr/bin/env bash
# Regenerate the sample logs of this folder (deterministic for the given seeds; see README.md).
set -euo pipefail
cd "$(dirname "$0")"
flexbearing simulate --scenario rig-case-1 --duration 2 --seed 1 --out rig-case-1.mcap
flexbearing simulate --scenario faults --duration 3 --seed 1 --out faults.mcap
flexbearing simulate --scenario rig-case-1 --duration 2 --seed 1 --truth-model reduced --out twin-rig-case-1.mcap
flexbearing simulate --scenario calibration --duration 2.2 --seed 1 --out calibration.mcap
