#!/usr/bin/env bash
# The main job on the embedded default (local files + SQLite, no servers to set up): collabd
# runs the flywheel — demonstrations -> v1 -> production -> collaboration (N=4) -> buffer full
# -> v2 fine-tuned, evaluated on the same seeds, gated -> summary. About 20 minutes on 2 cores
# (--quick: a few minutes). Extra flags go to `collab flywheel` (see --help).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
export COLLABD_BIN=${COLLABD_BIN:-$PWD/target/release/collabd}
exec .venv/bin/collab flywheel --dir "${OUT:-flywheel-run}" "$@"
