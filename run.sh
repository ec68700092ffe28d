#!/usr/bin/env bash
# crar in two commands on a fresh clone with only Python 3.11 on PATH:
#   ./run.sh train [crar train options]   set up what is missing, then train CRAR locally
#   ./run.sh test  [pytest options]       set up what is missing, then run the tests
# Also: ./run.sh setup (only the set-up), ./run.sh crar ARGS (any crar command in the venv).
set -euo pipefail
cd "$(dirname "$0")"

PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for c in python3.11 python3 python; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      PY=$c; break
    fi
  done
fi
[ -n "$PY" ] || { echo "run.sh: needs Python 3.11 on PATH (or PYTHON=/path/to/python3.11)" >&2; exit 2; }

# hide this machine's "Location ... is ignored" pip noise, keep pip's exit code
quiet_pip() { "$@" 2>&1 | { grep -v "^WARNING: Location" || true; }; return "${PIPESTATUS[0]}"; }

setup() {
  [ -x .venv/bin/python ] || "$PY" -m venv .venv
  local stamp=.venv/.crar-setup want
  want=$(cat pyproject.toml run.sh | "$PY" -c 'import hashlib, sys; print(hashlib.sha256(sys.stdin.buffer.read()).hexdigest())')
  if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "run.sh: setting up .venv (first run: a few minutes)" >&2
    quiet_pip .venv/bin/python -m pip install -q --upgrade pip
    # torch is pinned to 2.13.0, the CPU build. On PyPI the Linux wheel of torch is the CUDA
    # build (several GB); the CPU build is on the PyTorch index: set
    # CRAR_TORCH_INDEX=https://download.pytorch.org/whl/cpu to take it from there. (On this
    # project's CI machines pip finds the CPU wheel on local disk, so no index is needed.)
    quiet_pip .venv/bin/python -m pip install -q torch==2.13.0 ${CRAR_TORCH_INDEX:+--index-url "$CRAR_TORCH_INDEX"}
    quiet_pip .venv/bin/python -m pip install -q -e '.[dev,services,ray,onnx]'
    # compile the acting kernels (numba, about 6 s) into their on-disk cache now, so that the first
    # processes (a test's actors, a cluster's workers) load them instead of all compiling at once
    .venv/bin/python -c 'from crar_common import jit; print(f"run.sh: acting kernels compiled in {jit.warm_up():.1f} s")
from services.api import jsonscan; jsonscan.warm_up()' >&2
    echo "$want" > "$stamp"
  fi
}

# as `activate` would: subprocesses (Ray workers, the tests' servers) find the venv's python
export VIRTUAL_ENV="$PWD/.venv"
export PATH="$VIRTUAL_ENV/bin:$PATH"

verb=${1:-}
[ $# -gt 0 ] && shift
case "$verb" in
  setup) setup ;;
  train) setup; exec .venv/bin/crar train --local "$@" ;;
  test) setup; exec .venv/bin/python -m pytest -q "$@" ;;
  crar) setup; exec .venv/bin/crar "$@" ;;
  *) echo "usage: ./run.sh train [options] | ./run.sh test [pytest options] | ./run.sh setup | ./run.sh crar ARGS" >&2
     exit 2 ;;
esac
