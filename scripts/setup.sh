#!/usr/bin/env bash
# Installs the Debian/Ubuntu packages vsgrasp builds against (scripts/system_packages.sh lists
# them and why), only those dpkg-query does not report installed, and fetches the third-party
# mesh objects into the git-ignored cache (scripts/meshes.sh). Safe to run any number of times.
#   scripts/setup.sh            install what is missing
#   scripts/setup.sh --dry-run  print the packages it would install, one a line, install nothing
set -euo pipefail
# shellcheck source=scripts/system_packages.sh
source "$(dirname "$0")/system_packages.sh"

mapfile -t need < <(missing_packages "${BUILD_PACKAGES[@]}")
case "${1:-}" in
    --dry-run) [ ${#need[@]} -eq 0 ] || printf '%s\n' "${need[@]}" ;;
    "")
        apt_install "${need[@]}"
        "$(dirname "$0")/meshes.sh" setup
        ;;
    *) echo "usage: $0 [--dry-run]" >&2; exit 2 ;;
esac
