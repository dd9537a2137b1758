#!/usr/bin/env bash
# Runs every test: the Rust workspace, then the Python package's unit tests in each of its
# environments (made by `bash tests/setup.sh`). SERVOD_TEST_LOAD=N runs N busy processes
# beside the whole run, as a contended host would (the tests must pass under it).
set -euo pipefail
cd "$(dirname "$0")/.."
for v in .venv .venv-franka; do
    [ -x "$v/bin/python" ] || { echo "run.sh: no $v: run \`bash tests/setup.sh\` first" >&2; exit 2; }
done
load=${SERVOD_TEST_LOAD:-0}
pids=()
trap '[ ${#pids[@]} -eq 0 ] || kill "${pids[@]}" 2>/dev/null' EXIT
for _ in $(seq 1 "$load"); do
    sh -c 'while :; do :; done' &
    pids+=($!)
done
[ "$load" -eq 0 ] || echo "run.sh: $load busy processes beside the tests (pids ${pids[*]})"
cargo test --release --workspace
cd clients/python
../../.venv-franka/bin/python -m pytest -q tests
../../.venv/bin/python -m pytest -q tests_vision
