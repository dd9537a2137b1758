#!/usr/bin/env bash
# Sets up everything the tests need, idempotently, and says what it did: the system
# packages (as root, where apt-get exists), the tracker's environment `.venv` and the
# Franka side's `.venv-franka` from the pinned requirements, and the mark tracker's
# compiled module. Run from anywhere in the checkout: `bash tests/setup.sh`.
set -euo pipefail
cd "$(dirname "$0")/.."
export DEBIAN_FRONTEND=noninteractive
say() { echo "setup: $*"; }

# systemd-analyze (unit checks), cyclictest (servo-bench), Prometheus and promtool (the
# exporter's tests), ViSP's image data set (real calibration and tag images), python3's venv.
need=()
command -v systemd-analyze >/dev/null || need+=(systemd)
command -v cyclictest >/dev/null || need+=(rt-tests)
{ command -v prometheus >/dev/null && command -v promtool >/dev/null; } || need+=(prometheus)
[ -d /usr/share/visp-images-data/ViSP-images/calibration ] || need+=(visp-images-data)
python3 -c 'import ensurepip, venv' 2>/dev/null || need+=(python3-venv)
if [ ${#need[@]} -eq 0 ]; then
    say "system packages: all present"
elif [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    say "system packages: installing ${need[*]}"
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${need[@]}"
else
    say "system packages missing: ${need[*]} (install them as root; the tests that need them fail)"
fi

# A venv is (re)made only when its requirements changed since it was made: a stamp keeps
# their hash.
pip_install() { "$1"/bin/python -m pip install -q --disable-pip-version-check "${@:2}"; }
venv() {
    local dir=$1; shift
    local reqs=("$@")
    local hash
    hash=$(cat "${reqs[@]}" clients/python/pyproject.toml clients/python/native/Cargo.toml \
        clients/python/native/pyproject.toml | sha256sum | cut -d' ' -f1)
    if [ -f "$dir/.servod-setup" ] && [ "$(cat "$dir/.servod-setup")" = "$hash" ]; then
        say "$dir: up to date"
        return 1
    fi
    say "$dir: making it from ${reqs[*]}"
    rm -rf "$dir"
    python3 -m venv "$dir"
    local args=()
    for r in "${reqs[@]}"; do args+=(-r "$r"); done
    pip_install "$dir" "${args[@]}"
    pip_install "$dir" --no-deps -e clients/python
    echo "$hash" > "$dir/.servod-setup.pending"
    return 0
}
if venv .venv clients/python/requirements.txt clients/python/requirements-test.txt; then
    say ".venv: building the mark tracker's compiled module (servod_marks)"
    pip_install .venv --no-deps clients/python/native
    mv .venv/.servod-setup.pending .venv/.servod-setup
fi
if venv .venv-franka clients/python/requirements-franka.txt clients/python/requirements-dev.txt; then
    mv .venv-franka/.servod-setup.pending .venv-franka/.servod-setup
fi
say "done: run the tests with \`bash tests/run.sh\`"
