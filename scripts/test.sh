#!/usr/bin/env bash
# Runs every check and test: formatting and lints (cargo fmt, clippy -D warnings, ruff), Rust
# (all crates, release profile like every other build here) and Python (the collab package's
# unit tests and the end-to-end tests in tests/). Fails on the first that fails.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONUNBUFFERED=1
echo "== cargo fmt --check"
cargo fmt --all --check
echo "== cargo clippy -D warnings"
cargo clippy --release --workspace --exclude collab-py --all-targets --quiet -- -D warnings
echo "== ruff"
.venv/bin/ruff check python tests bench
echo "== cargo test (release; the crash tests build collab-data with its fault-injection kill points)"
cargo test --release --workspace --exclude collab-py
echo "== pytest"
.venv/bin/python -m pytest -q python/tests tests "$@"
echo "== rebuilding collab-data without kill points"
cargo build --release --quiet
