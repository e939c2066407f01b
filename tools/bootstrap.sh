#!/usr/bin/env bash
# Create .venv and install the project (with test extras) into it, once per pyproject change.
# pip's and setuptools' chatter goes to .venv/install.log; it is shown only if the install fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.installed-$(sha256sum "$root/pyproject.toml" | cut -c1-16)"
if [ ! -f "$stamp" ]; then
  echo "ncs: installing into $venv (once; log in $venv/install.log)" >&2
  python3 -m venv "$venv"
  log="$venv/install.log"
  if ! { "$venv/bin/python" -m pip install --quiet --upgrade pip \
         && "$venv/bin/python" -m pip install --quiet -e "$root[test]"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "ncs: the install failed (log above, and in $log)" >&2
    exit 1
  fi
  rm -f "$venv"/.installed-*
  touch "$stamp"
fi
