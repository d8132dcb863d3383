#!/usr/bin/env bash
# Runs every test: Rust (all crates, release profile like every other build here) and Python
# (the collab package's unit tests and the end-to-end tests in tests/).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
echo "== cargo test (release)"
cargo test --release --workspace --exclude collab-py
echo "== pytest"
.venv/bin/python -m pytest -q python/tests tests "$@"
