#!/usr/bin/env bash
# Mutation testing of the core modules with mutmut, against the fast unit tests (not run in CI).
#
#   tools/mutation.sh                      # every core module (slow: see README, Development)
#   tools/mutation.sh plant/triggers.py    # one module (or several), as a path in this repository
#   MUTANTS='ncs.network.links.xǁFateLogǁ*' tools/mutation.sh network/links.py   # some functions only
#
# mutmut names a mutant by the module it imports, and our modules import as ncs.<folder>.<module>
# from top-level folders (setuptools package-dir), so the run happens in a staging copy,
# .mutation/, laid out as ncs/<folder>/…: mutmut mutates that copy and the tests import it.
# Workers: 2 at most (MUTATION_WORKERS), the machine has 2 cores. Results: .mutation/results.txt.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/tools/bootstrap.sh" test
py="$root/.venv/bin/python"
"$py" -c "import mutmut" 2>/dev/null || "$py" -m pip install --quiet "mutmut>=3.10,<4"

CORE=(plant/triggers.py controller/sliding.py controller/adaptive.py controller/history.py plant/kinematics.py
      loop/metrics.py network/links.py network/eventqueue.py network/wire.py loop/plant_side.py
      loop/controller_side.py runtime/relay.py)
modules=("$@")
[ ${#modules[@]} -gt 0 ] || modules=("${CORE[@]}")
workers="${MUTATION_WORKERS:-2}"
[ "$workers" -le 2 ] || { echo "mutation: at most 2 workers on this machine" >&2; exit 2; }

stage="$root/.mutation"
rm -rf "$stage"
mkdir -p "$stage/ncs"
for folder in core plant controller network config loop runtime experiments cli; do
  cp -r "$root/$folder" "$stage/ncs/$folder"
done
# tools/ too: some tests run its scripts (tools/capacity.py, tools/wakeup_cost.py).
cp -r "$root/tests" "$root/docs" "$root/tools" "$root/README.md" "$stage/"
find "$stage" -name __pycache__ -prune -exec rm -rf {} +
only=""
for module in "${modules[@]}"; do
  [ -f "$root/$module" ] || { echo "mutation: no such module $module" >&2; exit 2; }
  only+="\"ncs/$module\", "
done
# The project's own pytest markers (a JSON list of strings is a TOML array).
markers="$("$py" -c 'import json, sys, tomllib; print(json.dumps(tomllib.load(open(sys.argv[1], "rb"))["tool"]["pytest"]["ini_options"]["markers"]))' "$root/pyproject.toml")"
cat >"$stage/pyproject.toml" <<EOF
[tool.mutmut]
source_paths = ["ncs"]
also_copy = ["docs", "tools", "README.md"]
only_mutate = [${only%, }]
pytest_add_cli_args = ["-p", "no:cacheprovider", "-m", "not integration", "--benchmark-skip"]
pytest_add_cli_args_test_selection = ["tests"]

[tool.pytest.ini_options]
testpaths = ["tests"]
markers = $markers
EOF
cd "$stage"
# mutmut imports the staged ncs (mutants/ncs) ahead of the editable install of the work tree.
# MUTANTS: mutmut's own name patterns (a method is ncs.<folder>.<module>.xǁ<Class>ǁ<method>__mutmut_<n>).
set -f  # the patterns' * are mutmut's, not the shell's
# shellcheck disable=SC2086
"$root/.venv/bin/mutmut" run --max-children "$workers" ${MUTANTS:-}
set +f
"$root/.venv/bin/mutmut" results --all true >"$stage/results.txt" 2>&1 || true
"$py" "$root/tools/mutation_score.py" "$stage" "${modules[@]}"
