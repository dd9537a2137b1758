#!/usr/bin/env bash
# Installs servod and its tools. Run from the repository root after
# `cargo build --release --workspace`, as root:
#     sudo deploy/install.sh
# DESTDIR=/some/root stages the files without touching the system (packaging, tests).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
DESTDIR=${DESTDIR:-}
PREFIX=${PREFIX:-/usr/local}
BIN_DIR=${BIN_DIR:-$root/target/release}

for b in servod servoctl servod-exporter mock-robot mock-tracker servo-bench servo-demo; do
    [ -x "$BIN_DIR/$b" ] || { echo "install.sh: $BIN_DIR/$b missing: run cargo build --release --workspace" >&2; exit 1; }
    install -D -m 0755 "$BIN_DIR/$b" "$DESTDIR$PREFIX/bin/$b"
done
# Configuration: never overwrite an integrator's file.
for f in servod.ron exporter.ron board.ron vision.env franka-bridge.env; do
    if [ -e "$DESTDIR/etc/servod/$f" ]; then
        install -D -m 0644 "$here/$f" "$DESTDIR/etc/servod/$f.example"
    else
        install -D -m 0644 "$here/$f" "$DESTDIR/etc/servod/$f"
    fi
done
install -D -m 0644 "$here/scenario.ron" "$DESTDIR/etc/servod/scenario.ron"
install -D -m 0644 "$here/iceoryx2.toml" "$DESTDIR/etc/iceoryx2/iceoryx2.toml"
for u in servod.service servod-exporter.service servod-vision.service servod-franka-bridge.service servod-cell.target \
         mock-robot.service mock-tracker.service; do
    install -D -m 0644 "$here/$u" "$DESTDIR/etc/systemd/system/$u"
done
install -D -m 0644 "$here/servod-tmpfiles.conf" "$DESTDIR/etc/tmpfiles.d/servod.conf"
install -D -m 0644 "$here/60-servod-cpu-dma-latency.rules" "$DESTDIR/etc/udev/rules.d/60-servod-cpu-dma-latency.rules"
# Monitoring: Prometheus rules and scrape example, the Grafana dashboard (for the monitoring host).
for f in prometheus/servod-alerts.yml prometheus/servod-alerts.test.yml prometheus/prometheus.yml grafana/servod-dashboard.json; do
    install -D -m 0644 "$here/$f" "$DESTDIR$PREFIX/share/servod/$f"
done
# The Python programs (servod-vision, servod-franka): the package and its pinned
# requirements, staged under $OPT/python; servod-python-setup makes the two venvs from them
# at their final place ($OPT/venv for the tracker, $OPT/venv-franka for the bridge, whose
# franka-sim pins another numpy). A venv cannot be moved, so under DESTDIR it is only staged.
OPT=${OPT:-/opt/servod}
py_src="$root/clients/python"
install -d "$DESTDIR$OPT/python"
for f in requirements.txt requirements-franka.txt pyproject.toml; do
    install -D -m 0644 "$py_src/$f" "$DESTDIR$OPT/python/$f"
done
(cd "$py_src" && find servod_py -name '*.py' -o -name '*.xml' | while read -r f; do
    install -D -m 0644 "$f" "$DESTDIR$OPT/python/$f"
done)
# The mark tracker's compiled part (servod_marks): a wheel built here, by cargo and the
# maturin its pyproject pins, for this machine's python3; servod-python-setup installs it.
rm -f "$DESTDIR$OPT/python/wheels"/servod_marks-*.whl
# One build at a time in this checkout (cargo and maturin share its target directory).
mkdir -p "$root/target"
flock "$root/target/.servod-marks-wheel.lock" \
    python3 -m pip wheel -q --disable-pip-version-check --no-deps -w "$DESTDIR$OPT/python/wheels" "$py_src/native"
install -D -m 0755 "$here/servod-python-setup" "$DESTDIR$PREFIX/sbin/servod-python-setup"
install -D -m 0644 "$root/README.md" "$DESTDIR$PREFIX/share/doc/servod/README.md"

if [ -z "$DESTDIR" ]; then
    id -u servod >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin servod
    systemd-tmpfiles --create /etc/tmpfiles.d/servod.conf
    OPT="$OPT" "$PREFIX/sbin/servod-python-setup"
    systemctl daemon-reload
    # Apply the PM QoS device's group now, not only at the next boot.
    udevadm control --reload 2>/dev/null && udevadm trigger --name-match=cpu_dma_latency 2>/dev/null || true
    echo "installed; the real cell: edit /etc/servod/{servod.ron,vision.env,franka-bridge.env}, then"
    echo "  systemctl enable --now servod-cell.target   (or servod alone: systemctl enable --now servod)"
fi
