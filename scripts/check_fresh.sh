#!/usr/bin/env bash
# Would a fresh Debian machine get every system package the build and tests need? Run by .ci/run
# after the set-up. Fails, naming the package, when
#   1. setup.sh / peer_tests.sh would skip a package that dpkg-query says is not installed
#      (their detection against dpkg-query's, package by package, with dpkg-query shimmed to
#      report that one package missing while every file on this machine stays in place — the
#      way clang's libclang.so.1 once passed for libclang-dev);
#   2. after the set-up, a listed package is not installed, or the file it is listed for is not
#      on the machine or does not belong to it (the list itself is wrong).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
# shellcheck source=scripts/system_packages.sh
source "$ROOT/scripts/system_packages.sh"

fail=0
shim="$(mktemp -d)"
trap 'rm -rf "$shim"' EXIT
real_dpkg_query="$(command -v dpkg-query)"

# detection SCRIPT ARGS...: the packages the script would install, as it decides on this machine.
detection() { "$@" 2>/dev/null; }

check_detects() { # LIST-NAME SCRIPT ARGS...
    local list="$1"; shift
    local -n rows="$list"
    local row pkg
    for row in "${rows[@]}"; do
        pkg="${row%%|*}"
        # dpkg-query that reports only $pkg as not installed.
        cat >"$shim/dpkg-query" <<SH
#!/usr/bin/env bash
for a in "\$@"; do [ "\$a" = "$pkg" ] && { echo "unknown ok not-installed"; exit 0; }; done
exec "$real_dpkg_query" "\$@"
SH
        chmod +x "$shim/dpkg-query"
        if ! PATH="$shim:$PATH" detection "$@" | grep -x "$pkg" >/dev/null; then
            echo "check_fresh: $* does not install $pkg when dpkg-query says it is not installed" >&2
            fail=1
        fi
    done
}

# owned_by FILE PKG: FILE (or what it links to) was installed by PKG or by a package PKG depends
# on (libclang-dev, pkg-config and python3-venv are such meta packages in Debian 12).
owned_by() {
    local owners deps name
    owners=$( { dpkg -S "$1"; dpkg -S "$(readlink -f "$1")"; } 2>/dev/null | cut -d: -f1 | tr ',' ' ')
    deps=$(dpkg-query -W -f='${Depends}, ${Pre-Depends}' "$2" 2>/dev/null | tr ',|' '\n\n' |
        sed -e 's/(.*)//' -e 's/:any//' -e 's/ //g')
    for name in $owners; do
        [ "$name" = "$2" ] && return 0
        printf '%s\n' "$deps" | grep -x "$name" >/dev/null && return 0
    done
    return 1
}

check_installed() { # LIST-NAME
    local -n rows="$1"
    local row pkg file why found
    for row in "${rows[@]}"; do
        IFS='|' read -r pkg file why <<<"$row"
        if ! pkg_installed "$pkg"; then
            echo "check_fresh: $pkg is not installed (needed: $why)" >&2
            fail=1
            continue
        fi
        # shellcheck disable=SC2086  # the listed file may be a glob
        found=$(compgen -G "$file" | head -n 1 || true)
        if [ -z "$found" ]; then
            echo "check_fresh: $pkg is installed but $file is not on this machine (fix scripts/system_packages.sh)" >&2
            fail=1
        elif ! owned_by "$found" "$pkg"; then
            echo "check_fresh: $found belongs neither to $pkg nor to a package it depends on (fix scripts/system_packages.sh)" >&2
            fail=1
        fi
    done
}

check_detects BUILD_PACKAGES "$ROOT/scripts/setup.sh" --dry-run
check_detects PEER_PACKAGES "$ROOT/scripts/peer_tests.sh" missing
case "${1:-}" in
    --detection-only) ;;
    "") check_installed BUILD_PACKAGES; check_installed PEER_PACKAGES ;;
    *) echo "usage: $0 [--detection-only]" >&2; exit 2 ;;
esac
if [ "$fail" -ne 0 ]; then exit 1; fi
echo "check_fresh: the set-up detects and installs all ${#BUILD_PACKAGES[@]} build and ${#PEER_PACKAGES[@]} peer packages"
