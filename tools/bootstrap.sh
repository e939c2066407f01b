#!/usr/bin/env bash
# Create .venv and install the project into it, once per pyproject change: `tools/bootstrap.sh` for
# the ncs command, `tools/bootstrap.sh test` with the test extras too (pytest, hypothesis, Dask, …).
# pip's and setuptools' chatter goes to .venv/install.log; it is shown only if the install fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
digest="$(sha256sum "$root/pyproject.toml" | cut -c1-16)"
with_tests="$venv/.installed-test-$digest"  # the project and its test extras
base="$venv/.installed-$digest"             # the project alone
if [ "${1:-}" = "test" ]; then
  wanted="$with_tests" target="$root[test]" what="the project and its test tools"
else
  wanted="$base" target="$root" what="the project"
fi
if [ ! -f "$wanted" ] && { [ "${1:-}" = "test" ] || [ ! -f "$with_tests" ]; }; then
  echo "ncs: installing $what into $venv (once, a minute or two; log in $venv/install.log)" >&2
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  log="$venv/install.log"
  # --no-compile: pip would byte-compile every module of every package (numpy, scipy, matplotlib,
  # Dask, …: about 30 of the 57 s of a fresh install measured here); Python compiles the modules a
  # command imports the first time it imports them, and caches them as usual.
  if ! { "$venv/bin/python" -m pip install --quiet --upgrade pip \
         && "$venv/bin/python" -m pip install --quiet --no-compile -e "$target"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "ncs: the install failed (log above, and in $log)" >&2
    exit 1
  fi
  # A stamp of another pyproject is stale; the base stamp stays valid beside the test stamp.
  find "$venv" -maxdepth 1 -name '.installed-*' ! -name "*-$digest" -delete
  touch "$wanted"
  echo "ncs: installed" >&2
fi
