#!/usr/bin/env bash
# Create (or update) ./.venv with nsac_jax installed in editable mode.
# Usage: bash scripts/venv.sh [EXTRA]     e.g. `bash scripts/venv.sh test`
# Picks Python 3.12 (pyenv or PATH) when present, since it gets a newer jax than 3.11;
# falls back to python3 (>= 3.11). Set NSAC_PYTHON to force an interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
pick_python() {
  if [ -n "${NSAC_PYTHON:-}" ]; then echo "$NSAC_PYTHON"; return; fi
  if command -v python3.12 >/dev/null 2>&1 && python3.12 -c '' 2>/dev/null; then echo python3.12; return; fi
  if command -v pyenv >/dev/null 2>&1; then
    v=$(pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9](\.|$)' | sort -V | head -n 1 || true)
    if [ -n "$v" ]; then echo "$(pyenv root)/versions/$v/bin/python3"; return; fi
  fi
  echo python3
}
PY=$(pick_python)
"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "nsac_jax needs Python >= 3.11"'
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
if [ $# -gt 0 ]; then spec=".[$1]"; else spec="."; fi
.venv/bin/python -m pip install -q -e "$spec"
.venv/bin/python -c 'import sys, jax; print(f"nsac_jax venv ready: Python {sys.version.split()[0]}, jax {jax.__version__}")'
