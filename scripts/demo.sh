#!/usr/bin/env bash
# The main job on the embedded default (local files, no servers): record real MetaWorld
# scripted-expert episodes to MCAP, ingest them into a LeRobot v3.0 dataset, show it.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
OUT=${OUT:-demo-out}
mkdir -p "$OUT"
.venv/bin/collab collect --suite MT10 --episodes-per-task ${EPISODES_PER_TASK:-2} --out "$OUT/recordings"
target/release/collab-data ingest "$OUT/recordings" --dataset "$OUT/datasets/mt10-demos"
target/release/collab-data info "$OUT/datasets/mt10-demos"
target/release/collab-data episodes "$OUT/datasets/mt10-demos" | head -25
