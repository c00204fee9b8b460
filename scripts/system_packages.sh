# The Debian packages vsgrasp needs, one table for scripts/setup.sh, scripts/peer_tests.sh and
# scripts/check_fresh.sh (sourced, not run). A package counts as present only when dpkg-query
# says "install ok installed": a file that looks like it can come with another package (clang
# ships libclang.so.1 and libclang-cpp.so, but clang-sys needs libclang-dev's unversioned
# libclang.so), so no script decides by a file.
#
# Each row: package | a file the build or tests open, installed by that package or one it
# depends on | why.

# shellcheck disable=SC2034
BUILD_PACKAGES=(
    "libopencv-dev|/usr/lib/x86_64-linux-gnu/pkgconfig/opencv4.pc|the opencv crate links OpenCV 4 (SIFT, RANSAC, hand-eye, chessboard) found by pkg-config"
    "clang|/usr/bin/clang|the opencv crate's binding generator parses OpenCV's headers with clang"
    "libclang-dev|/usr/lib/llvm-*/lib/libclang.so|clang-sys (under the opencv crate) loads the unversioned libclang.so"
    "pkg-config|/usr/bin/pkg-config|finds OpenCV for the opencv crate"
    "fonts-dejavu-core|/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf|the figures' font (plotters draws text with it)"
)

# shellcheck disable=SC2034
PEER_PACKAGES=(
    "python3-venv|/usr/lib/python3*/ensurepip/__init__.py|the venv for the franka-sim and pyrealsense2 peers"
    "libusb-1.0-0|/usr/lib/x86_64-linux-gnu/libusb-1.0.so.0|librealsense2 (from the pyrealsense2 wheel) links libusb"
    "libpython3.11|/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0|the pyrealsense2 wheel's librealsense2 links libpython3.11"
    "iproute2|/bin/ip|brings up loopback in the franka-sim tests' private network namespace"
    "util-linux|/usr/bin/unshare|creates that namespace (unshare -n)"
)

# pkg_installed NAME: true when dpkg-query reports NAME as installed.
pkg_installed() {
    [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null)" = "install ok installed" ]
}

# missing_packages ROW...: prints the package names of the rows that are not installed.
missing_packages() {
    local row
    for row in "$@"; do
        pkg_installed "${row%%|*}" || printf '%s\n' "${row%%|*}"
    done
}

# apt_install NAME...: installs the named packages (root, or through sudo).
apt_install() {
    [ $# -gt 0 ] || return 0
    if ! command -v dpkg-query >/dev/null 2>&1; then
        echo "setup: no dpkg-query: this script installs Debian/Ubuntu packages; install by hand: $*" >&2
        return 1
    fi
    local sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    echo "setup: installing $*" >&2
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq "$@" >/dev/null
}
