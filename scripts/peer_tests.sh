#!/usr/bin/env bash
# The real backends' tests and lints, as CI runs them after `cargo test --workspace --release`:
#   1. clippy over every target with every feature (the hardware backends included), -D warnings;
#   2. the D415 backend against librealsense's software device (tests/d415_software.rs);
#   3. the Panda backend, the real-time runner and `vsgrasp run`'s failures against franka-sim in
#      a private network namespace (tests/panda_sim.rs, run_realtime.rs, run_cli.rs).
# One feature set (`hardware`) for all, so everything is built once. Idempotent set-up: Debian
# packages that dpkg-query does not report installed (scripts/system_packages.sh), the Python peers from PyPI into .cache/peers (git-ignored).
#   scripts/peer_tests.sh          set up and run everything
#   scripts/peer_tests.sh setup    set up only (what .ci/run does before the README's command)
#   scripts/peer_tests.sh missing  print the Debian packages setup would install, one a line
# Needs root (apt-get, and `unshare -n` for the namespace).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
# shellcheck source=scripts/system_packages.sh
source scripts/system_packages.sh

need_root() {
    if [ "$(id -u)" -ne 0 ] && ! unshare -n true 2>/dev/null; then
        echo "peer_tests: the franka-sim tests run in a private network namespace (unshare -n)," \
            "which needs root or CAP_SYS_ADMIN; run as root: sudo $0" >&2
        exit 1
    fi
}

setup() {
    need_root
    local need
    mapfile -t need < <(missing_packages "${PEER_PACKAGES[@]}")
    apt_install "${need[@]}"
    scripts/franka_sim_peer.sh setup
    scripts/realsense_peer.sh setup
}

case "${1:-all}" in
    setup) setup ;;
    missing) missing_packages "${PEER_PACKAGES[@]}" ;;
    all)
        setup
        eval "$(scripts/realsense_peer.sh env 2>/dev/null)"
        cargo clippy --release --workspace --all-targets --all-features -- -D warnings
        timeout 900 cargo test --release --features hardware --test d415_software
        VSGRASP_FEATURES=hardware scripts/franka_sim_peer.sh test
        echo "peer_tests: all passed"
        ;;
    *) echo "usage: $0 [setup|missing]" >&2; exit 2 ;;
esac
