#!/usr/bin/env bash
# The third-party mesh objects (sim `--objects random:0-99`, `mesh:mug`, `toys`): pybullet's
# `pybullet_data` (zlib licence), fetched from PyPI as the pinned wheel into the git-ignored
# .cache/meshes, checked against its sha256, and only the meshes and the licence extracted.
# Nothing from it is committed. Idempotent: a complete extraction is kept.
#   scripts/meshes.sh setup   fetch and extract if missing (scripts/setup.sh calls it)
#   scripts/meshes.sh dir     print the directory the simulator reads (VSGRASP_MESH_DIR)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
CACHE="$ROOT/.cache/meshes"
OUT="$CACHE/pybullet_data"
VERSION=3.2.7
WHEEL="pybullet-$VERSION-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl"
SHA256=5d858abf7c12a21ef3ed351cf81dac1b5e486ec25c9ab59bfc84beb89034edff

setup() {
    if [ -s "$OUT/COMPLETE" ]; then
        return 0
    fi
    mkdir -p "$CACHE"
    if ! echo "$SHA256  $CACHE/$WHEEL" | sha256sum -c --status 2>/dev/null; then
        echo "meshes: fetching pybullet $VERSION from PyPI into $CACHE" >&2
        python3 -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
            --platform manylinux2014_x86_64 --python-version 3.11 --implementation cp \
            "pybullet==$VERSION" -d "$CACHE"
        echo "$SHA256  $CACHE/$WHEEL" | sha256sum -c --quiet
    fi
    rm -rf "$OUT"
    python3 - "$CACHE/$WHEEL" "$OUT" <<'PY'
import re, sys, zipfile, pathlib
wheel, out = sys.argv[1], pathlib.Path(sys.argv[2])
keep = re.compile(r"pybullet_data/(random_urdfs/\d{3}/\d{3}\.obj|objects/mug(_col)?\.obj"
                  r"|toys/(cube|cylinder|prism)\.obj)$")
n = 0
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if keep.match(name):
            dest = out / name.removeprefix("pybullet_data/")
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(z.read(name))
            n += 1
    licence = next(x for x in z.namelist() if x.endswith(".dist-info/LICENSE.txt"))
    (out / "LICENSE.txt").write_bytes(z.read(licence))
if n != 1005:
    sys.exit(f"meshes: expected 1005 meshes in {wheel}, found {n}")
(out / "COMPLETE").write_text(f"{n} meshes from {pathlib.Path(wheel).name}\n")
PY
    echo "meshes: $(cat "$OUT/COMPLETE") in $OUT" >&2
}

case "${1:-setup}" in
    setup) setup ;;
    dir) echo "$OUT" ;;
    *) echo "usage: $0 [setup|dir]" >&2; exit 2 ;;
esac
