#!/usr/bin/env bash
# Creates (or reuses) the project's Python environment in .venv and builds everything.
# Idempotent: a second run only rebuilds what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv

find_python312() {
  local c
  if command -v pyenv >/dev/null 2>&1; then
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9](\.|$)' | sort -V); do
      c="$(pyenv root)/versions/$v/bin/python3"
      [ -x "$c" ] && { echo "$c"; return 0; }
    done
  fi
  for c in python3.12 python3.13; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; assert sys.version_info >= (3, 12)' 2>/dev/null; then
      command -v "$c"; return 0
    fi
  done
  if python3 -c 'import sys; assert sys.version_info >= (3, 12)' 2>/dev/null; then command -v python3; return 0; fi
  return 1
}

if [ ! -x "$VENV/bin/python" ]; then
  PY=$(find_python312) || {
    echo "setup: no Python >= 3.12 found (lerobot >= 0.5 needs it)." >&2
    echo "setup: install one (e.g. 'pyenv install 3.12') and run scripts/setup.sh again." >&2
    exit 1
  }
  echo "setup: creating .venv with $PY"
  "$PY" -m venv "$VENV"
fi

# Debian packages the tests need, installed when missing and apt-get can run (root or
# passwordless sudo): headless Chromium for the browser tests (tests/browser.py drives it through
# Playwright's executable_path; Playwright's own browser download does not work here), and
# PostgreSQL 15 for the registry and scheduler suites on PostgreSQL (tests start a private server
# with initdb + pg_ctl). Without them those tests skip and say why.
APT_WANT=()
command -v chromium >/dev/null 2>&1 || APT_WANT+=(chromium)
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || APT_WANT+=(postgresql)
if [ ${#APT_WANT[@]} -gt 0 ] && command -v apt-get >/dev/null 2>&1; then
  SUDO=()
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO=(sudo -n); else SUDO=(none); fi
  fi
  if [ "${SUDO[*]}" = none ]; then
    echo "setup: ${APT_WANT[*]} missing and apt-get needs root: their tests will skip (apt-get install ${APT_WANT[*]})" >&2
  else
    echo "setup: installing ${APT_WANT[*]} (apt-get)"
    APT_LOG=$(mktemp)
    if "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq >"$APT_LOG" 2>&1 &&
       "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${APT_WANT[@]}" >>"$APT_LOG" 2>&1; then
      rm -f "$APT_LOG"
    else
      tail -n 20 "$APT_LOG" >&2
      echo "setup: apt-get install ${APT_WANT[*]} failed (log: $APT_LOG): their tests will skip" >&2
    fi
  fi
fi

STAMP=$VENV/.requirements.sha
WANT=$(sha256sum python/requirements-dev.txt | cut -d' ' -f1)
if [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
  echo "setup: installing Python packages (first time: torch with its CUDA wheels, ~3 GB)"
  "$VENV/bin/python" -m pip install --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install --progress-bar off -r python/requirements-dev.txt | grep -v "^Requirement already satisfied"
  echo "$WANT" > "$STAMP"
fi

if [ -f python/pyproject.toml ]; then
  echo "setup: building the collab Python package (maturin develop --release)"
  (cd python && VIRTUAL_ENV=$VENV PATH=$VENV/bin:$PATH CARGO_TARGET_DIR=$ROOT/target/maturin \
     maturin develop --release --quiet)
fi

if [ -f Cargo.toml ]; then
  echo "setup: building the Rust workspace (release)"
  cargo build --release --quiet  # default members; collab-py is built by maturin above
fi
echo "setup: done. Activate with: source .venv/bin/activate"
