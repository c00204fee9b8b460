#!/usr/bin/env bash
# librealsense for the D415 backend (feature d415) without a Debian package: the PyPI wheel
# pyrealsense2 carries the whole C API in its Python extension module. A copy patched with
# patchelf (SONAME librealsense2.so.2.56, NEEDED libpython3.11, RUNPATH $ORIGIN) plus a
# pkg-config file lets realsense-sys link it. Idempotent; cached in .cache/peers/realsense.
#   eval "$(scripts/realsense_peer.sh env)"   set PKG_CONFIG_PATH / LD_LIBRARY_PATH
#   scripts/realsense_peer.sh test            run the D415 tests against the software device
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
CACHE="$ROOT/.cache/peers"
VENV="$CACHE/rs-venv"
LIB="$CACHE/realsense"
PYRS_VERSION=2.56.5.9235
# shellcheck source=scripts/system_packages.sh
source "$ROOT/scripts/system_packages.sh"

setup() {
    mkdir -p "$CACHE"
    if ! "$VENV/bin/python" -c "import pyrealsense2" 2>/dev/null || [ ! -x "$VENV/bin/patchelf" ]; then
        python3 -m venv "$VENV"
        "$VENV/bin/pip" install -q --disable-pip-version-check "pyrealsense2==$PYRS_VERSION" patchelf
    fi
    if ! pkg_installed libusb-1.0-0; then
        echo "realsense_peer: libusb-1.0-0 is not installed; run: scripts/peer_tests.sh setup" >&2
        exit 1
    fi
    local pylib
    pylib="$(python3 -c 'import sysconfig; print(sysconfig.get_config_var("LIBDIR"))')"
    if [ ! -s "$LIB/librealsense2.so.2.56" ]; then
        mkdir -p "$LIB"
        local so
        so="$(ls "$VENV"/lib/python3.11/site-packages/pyrealsense2/pyrealsense2.cpython-311-*.so)"
        cp "$so" "$LIB/librealsense2.so.2.56.tmp"
        "$VENV/bin/patchelf" --set-soname librealsense2.so.2.56 \
            --add-needed libpython3.11.so.1.0 --set-rpath "\$ORIGIN:$pylib" \
            "$LIB/librealsense2.so.2.56.tmp"
        mv "$LIB/librealsense2.so.2.56.tmp" "$LIB/librealsense2.so.2.56"
    fi
    ln -sf librealsense2.so.2.56 "$LIB/librealsense2.so"
    cat >"$LIB/realsense2.pc" <<PC
prefix=$LIB
libdir=\${prefix}
includedir=\${prefix}
Name: realsense2
Description: librealsense2 from the pyrealsense2 wheel
Version: 2.56.5
Libs: -L\${libdir} -lrealsense2 -Wl,-rpath,\${libdir}
Cflags:
PC
}

case "${1:-}" in
    setup) setup ;;
    env)
        setup >&2
        echo "export PKG_CONFIG_PATH=\"$LIB\${PKG_CONFIG_PATH:+:\$PKG_CONFIG_PATH}\""
        echo "export LD_LIBRARY_PATH=\"$LIB\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}\""
        ;;
    test)
        setup
        export PKG_CONFIG_PATH="$LIB${PKG_CONFIG_PATH:+:$PKG_CONFIG_PATH}"
        export LD_LIBRARY_PATH="$LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
        cd "$ROOT"
        timeout 900 cargo test --release --features d415 --test d415_software
        ;;
    *) echo "usage: $0 setup|env|test" >&2; exit 2 ;;
esac
