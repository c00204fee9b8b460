#!/usr/bin/env bash
# franka-sim peer for the Panda backend tests.
#   scripts/franka_sim_peer.sh setup   idempotent: venv with franka-sim in .cache/peers, offline model
#   scripts/franka_sim_peer.sh test [ARGS]  setup, build the tests, then run server + tests (ARGS go
#                                      to the test binaries, e.g. --ignored) in a private
#                                      network namespace (loopback only), each bounded by a timeout
# The tests: tests/panda_sim.rs (backend), tests/run_realtime.rs (the one runner on the Panda
# backend: `vsgrasp run`'s grasps, and robot-side calibration), tests/run_cli.rs (the command's failures; needs VSGRASP_FEATURES=hardware and
# librealsense, see scripts/peer_tests.sh). Needs root (or CAP_SYS_ADMIN) for `unshare -n`.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
CACHE="$ROOT/.cache/peers"
VENV="$CACHE/franka-sim-venv"
MODEL="$CACHE/fr3_nomesh_v2.xml"
FRANKA_SIM_VERSION=1.1.7
FEATURES="${VSGRASP_FEATURES:-panda}"
TESTS=()
for t in ${VSGRASP_SIM_TESTS:-panda_sim run_realtime run_cli}; do TESTS+=(--test "$t"); done

setup() {
    mkdir -p "$CACHE"
    if ! "$VENV/bin/python" -c "import franka_sim, mujoco" 2>/dev/null; then
        echo "franka_sim_peer: creating $VENV"
        python3 -m venv "$VENV"
        "$VENV/bin/pip" install -q --disable-pip-version-check "franka-sim==$FRANKA_SIM_VERSION"
    fi
    if [ ! -s "$MODEL" ]; then
        "$VENV/bin/python" "$ROOT/scripts/franka_sim_peer.py" build-model "$MODEL"
    fi
}

# Inside the namespace: loopback up, server in the background, test, server stopped by PID.
inner() {
    ip link set lo up
    local log="$CACHE/franka_sim_server.log"
    # The simulated control box gets the CPU first, as the real one has its own computer; the
    # tests' own perception work must not slow its 1 kHz physics below real time.
    timeout 900 nice -n -5 "$VENV/bin/python" "$ROOT/scripts/franka_sim_peer.py" serve "$MODEL" \
        --protocol-version 5 --gripper-object-width 0.03 >"$log" 2>&1 &
    SERVER_PID=$!
    trap 'kill "$SERVER_PID" 2>/dev/null || true; wait "$SERVER_PID" 2>/dev/null || true' EXIT
    local up=0
    for _ in $(seq 1 300); do
        if (exec 3<>/dev/tcp/127.0.0.1/1337) 2>/dev/null && (exec 3<>/dev/tcp/127.0.0.1/1338) 2>/dev/null; then
            up=1
            break
        fi
        if ! kill -0 "$SERVER_PID" 2>/dev/null; then break; fi
        sleep 0.1
    done
    if [ "$up" != 1 ]; then
        echo "franka_sim_peer: the server did not come up; its log ($log):" >&2
        tail -n 40 "$log" >&2
        exit 1
    fi
    cd "$ROOT"
    local rc=0
    timeout 900 cargo test --offline --no-fail-fast --release --features "$FEATURES" "${TESTS[@]}" \
        -- --test-threads=1 --nocapture "$@" || rc=$?
    if [ "$rc" != 0 ]; then
        # libfranka names a reflex but not the joint or value; the simulator's log does.
        echo "franka_sim_peer: tests failed (exit $rc); the simulator's reflexes ($log):" >&2
        grep -E "aborting the motion|motion limit violated" "$log" | tail -n 20 >&2 || true
    fi
    return "$rc"
}

case "${1:-}" in
    setup) setup ;;
    test)
        setup
        cd "$ROOT"
        cargo test --release --features "$FEATURES" "${TESTS[@]}" --no-run
        if ! unshare -n true 2>/dev/null; then
            echo "franka_sim_peer: cannot create a network namespace (unshare -n needs root or" \
                "CAP_SYS_ADMIN); run as root, e.g. sudo $0 test" >&2
            exit 1
        fi
        unshare -n "$0" inner "${@:2}"
        ;;
    inner) inner "${@:2}" ;;
    *) echo "usage: $0 setup|test" >&2; exit 2 ;;
esac
