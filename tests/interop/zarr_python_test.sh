#!/usr/bin/env bash
# Interop with zarr-python 3 (PyPI, in a virtual environment under the build folder):
#  1. a real volume ingested by brickray reads back through zarr-python bit for bit against the
#     source file, with brickray's attributes;
#  2. arrays written by zarr-python (zstd float32 3D, uncompressed uint16 4D) are indexed by
#     `brickray index`, and the grid's value range matches numpy's;
#  3. brickray renders a store zarr-python wrote (fuel, 3D, zstd, no brickray attributes) to
#     the same PNG as the source file rendered from memory.
# Usage: zarr_python_test.sh BRICKRAY_BINARY BUILD_DIR DATA_DIR
# Exit 77 (CTest: skipped) when the data folder is absent or PyPI cannot be reached.
set -euo pipefail
brickray="$1"; build="$2"; data="$3"
venv="$build/zarr-venv"
if [[ ! -f "$data/fuel/fuel_64x64x64_uint8.nhdr" ]]; then
  echo "real data folder not found ($data): skipped"; exit 77
fi
if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c "import zarr, numpy" 2>/dev/null; then
  rm -rf "$venv"
  if ! /usr/bin/python3 -m venv "$venv" || ! "$venv/bin/pip" install -q "zarr>=3,<4" numpy; then
    echo "cannot set up zarr-python from PyPI in $venv: skipped"; rm -rf "$venv"; exit 77
  fi
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$brickray" ingest "$data/fuel/fuel_64x64x64_uint8.nhdr" -o "$work/fuel.zarr" --brick 32
"$brickray" ingest "$data/headsq_ct/quarter.nhdr" -o "$work/headsq.zarr" --brick 32
"$venv/bin/python" - "$work" "$data" <<'PY'
import sys, zarr, numpy as np
work, data = sys.argv[1], sys.argv[2]
fuel = zarr.open_array(f"{work}/fuel.zarr", mode="r")
raw = np.fromfile(f"{data}/fuel/fuel_64x64x64_uint8.raw", dtype=np.uint8).reshape(64, 64, 64)
assert fuel.shape == (1, 64, 64, 64) and fuel.dtype == np.uint8, (fuel.shape, fuel.dtype)
assert (fuel[0] == raw).all(), "fuel differs"
assert fuel.attrs["brickray"]["valueRange"][0] == [float(raw.min()), float(raw.max())]
head = zarr.open_array(f"{work}/headsq.zarr", mode="r")
slices = [np.fromfile(f"{data}/headsq_ct/quarter.{i}", dtype="<i2").reshape(64, 64) for i in range(1, 94)]
assert head.dtype == np.int16 and head.shape == (1, 93, 64, 64), (head.dtype, head.shape)
assert (head[0] == np.stack(slices)).all(), "headsq differs"
print("zarr-python reads brickray's stores bit for bit (fuel uint8, headsq int16)")
rng = np.random.default_rng(7)
a = zarr.create_array(store=f"{work}/f32.zarr", shape=(30, 20, 25), chunks=(16, 16, 16), dtype="float32",
                      compressors=zarr.codecs.ZstdCodec(level=1))
a[:] = rng.random((30, 20, 25), dtype=np.float32) * 10 - 3
b = zarr.create_array(store=f"{work}/u16.zarr", shape=(2, 9, 9, 9), chunks=(1, 8, 8, 8), dtype="uint16", compressors=None)
b[:] = np.arange(2 * 729, dtype=np.uint16).reshape(2, 9, 9, 9)
np.save(f"{work}/f32_range.npy", np.array([a[:].min(), a[:].max()], dtype=np.float32))
c = zarr.create_array(store=f"{work}/fuel_py.zarr", shape=(64, 64, 64), chunks=(32, 32, 32), dtype="uint8",
                      compressors=zarr.codecs.ZstdCodec(level=5))
c[:] = raw
PY
"$brickray" index "$work/f32.zarr"
"$brickray" index "$work/u16.zarr"
"$venv/bin/python" - "$work" <<'PY'
import sys, struct, numpy as np
work = sys.argv[1]
def value_range(path):
    b = open(path, "rb").read()
    assert b[:8] == b"BRGRID01", path
    return struct.unpack_from("<ff", b, 8 + 4 + 24)
lo, hi = value_range(f"{work}/f32.zarr/minmax/t0.grid")
want = np.load(f"{work}/f32_range.npy")
assert (np.float32(lo), np.float32(hi)) == (want[0], want[1]), ((lo, hi), want)
assert value_range(f"{work}/u16.zarr/minmax/t1.grid") == (729.0, 1457.0)
print("brickray index reads zarr-python's arrays (zstd float32 3D, raw uint16 4D)")
PY
for v in "$data/fuel/fuel_64x64x64_uint8.nhdr" "$work/fuel_py.zarr"; do
  n="$(basename "$v")"
  cat > "$work/$n.json" <<JSON
{"volume": {"path": "$v"}, "camera": {"eye": [150, -80, 100], "lookAt": [31.5, 31.5, 31.5], "up": [0, 0, 1], "fovy": 34},
 "image": {"width": 96, "height": 96}, "render": {"mode": "iso", "iso": {"values": [20]}}}
JSON
  "$brickray" render "$work/$n.json" -o "$work/$n.png"
done
cmp "$work/fuel_64x64x64_uint8.nhdr.png" "$work/fuel_py.zarr.png"
echo "brickray renders zarr-python's store to the same pixels as the source file"
