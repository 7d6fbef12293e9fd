#!/usr/bin/env bash
# Interop with zarr-python 3 and the OME-Zarr tools (PyPI, in a virtual environment under the
# build folder):
#  1. a real volume ingested by brickray reads back through zarr-python bit for bit against the
#     source file, with brickray's attributes; its pyramid (OME-Zarr 0.5) validates with
#     ome-zarr-models and reads with ome-zarr, and each level is the documented mean of the
#     level below (integers rounded half up), computed here with numpy;
#  2. arrays written by zarr-python (zstd float32 3D, uncompressed uint16 4D) are indexed by
#     `brickray index`, and the grid's value range matches numpy's;
#  3. brickray renders a store zarr-python wrote (fuel, 3D, zstd, no brickray attributes) to
#     the same PNG as the source file rendered from memory, and an OME-Zarr pyramid written by
#     ome-zarr (its own downsampling, dataset paths s0…s4) renders in place: at lod "full" the
#     same PNG, at lod "auto" through its coarser levels;
#  4. `brickray index --levels auto` turns zarr-python's single array into a pyramid in place.
# Usage: zarr_python_test.sh BRICKRAY_BINARY BUILD_DIR DATA_DIR
# Exit 77 (CTest: skipped) when the data folder is absent or PyPI cannot be reached.
set -euo pipefail
brickray="$1"; build="$2"; data="$3"
venv="$build/zarr-venv"
if [[ ! -f "$data/fuel/fuel_64x64x64_uint8.nhdr" ]]; then
  echo "real data folder not found ($data): skipped"; exit 77
fi
if [[ ! -x "$venv/bin/python" ]] || ! "$venv/bin/python" -c "import zarr, numpy, ome_zarr, ome_zarr_models" 2>/dev/null; then
  rm -rf "$venv"
  if ! /usr/bin/python3 -m venv "$venv" || ! "$venv/bin/pip" install -q "zarr>=3,<4" numpy ome-zarr ome-zarr-models; then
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
fuel = zarr.open_array(f"{work}/fuel.zarr/0", mode="r")
raw = np.fromfile(f"{data}/fuel/fuel_64x64x64_uint8.raw", dtype=np.uint8).reshape(64, 64, 64)
assert fuel.shape == (1, 64, 64, 64) and fuel.dtype == np.uint8, (fuel.shape, fuel.dtype)
assert (fuel[0] == raw).all(), "fuel differs"
assert fuel.attrs["brickray"]["valueRange"][0] == [float(raw.min()), float(raw.max())]
head = zarr.open_array(f"{work}/headsq.zarr/0", mode="r")
slices = [np.fromfile(f"{data}/headsq_ct/quarter.{i}", dtype="<i2").reshape(64, 64) for i in range(1, 94)]
assert head.dtype == np.int16 and head.shape == (1, 93, 64, 64), (head.dtype, head.shape)
assert (head[0] == np.stack(slices)).all(), "headsq differs"
print("zarr-python reads brickray's stores bit for bit (fuel uint8, headsq int16)")
from ome_zarr_models.v05.image import Image as OmeImage
from ome_zarr.io import parse_url
from ome_zarr.reader import Reader

def mean_up(a):
    # The documented filter: the mean of each 2x2x2 block (a block at an odd far edge averages
    # the voxels it has), integers rounded half up: floor((2 sum + n) / (2 n)).
    dz, dy, dx = a.shape
    pad = np.zeros(((dz + 1) // 2 * 2, (dy + 1) // 2 * 2, (dx + 1) // 2 * 2), np.int64)
    cnt = np.zeros_like(pad)
    pad[:dz, :dy, :dx] = a
    cnt[:dz, :dy, :dx] = 1
    def blocks(v):
        return v.reshape(v.shape[0] // 2, 2, v.shape[1] // 2, 2, v.shape[2] // 2, 2).sum(axis=(1, 3, 5))
    s, n = blocks(pad), blocks(cnt)
    return (2 * s + n) // (2 * n)

for name, want_levels in (("fuel", 2), ("headsq", 3)):
    path = f"{work}/{name}.zarr"
    group = zarr.open_group(path, mode="r")
    OmeImage.from_zarr(group)  # raises on any violation of the OME-Zarr 0.5 schema
    ome = group.attrs["ome"]
    assert ome["version"] == "0.5", ome
    ms = ome["multiscales"][0]
    assert [a["name"] for a in ms["axes"]] == ["t", "z", "y", "x"], ms["axes"]
    assert [d["path"] for d in ms["datasets"]] == [str(k) for k in range(want_levels)], ms["datasets"]
    nodes = list(Reader(parse_url(path))())
    assert len(nodes[0].data) == want_levels, (name, len(nodes[0].data))
    for k in range(1, want_levels):
        below = zarr.open_array(f"{path}/{k - 1}", mode="r")[0]
        level = zarr.open_array(f"{path}/{k}", mode="r")
        assert level.metadata.dimension_names == ("t", "z", "y", "x"), level.metadata.dimension_names
        assert (level[0] == mean_up(below)).all(), f"{name} level {k} is not the mean of level {k - 1}"
print("brickray's pyramids validate with ome-zarr-models, read with ome-zarr, and each level is the rounded mean")
from ome_zarr.writer import write_image
write_image(raw, group=zarr.open_group(f"{work}/fuel_ome.zarr", mode="w"), axes="zyx",
            storage_options=dict(chunks=(32, 32, 32)))
assert zarr.open_group(f"{work}/fuel_ome.zarr", mode="r").attrs["ome"]["multiscales"][0]["datasets"][1]["path"] == "s1"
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
cp -r "$work/f32.zarr" "$work/f32_pyramid.zarr"
"$brickray" index "$work/f32_pyramid.zarr" --levels auto
"$venv/bin/python" - "$work" <<'PY'
import sys, struct, numpy as np
work = sys.argv[1]
def crc32c(data):
    c = 0xFFFFFFFF
    table = [0] * 256
    for i in range(256):
        x = i
        for _ in range(8):
            x = (x >> 1) ^ 0x82F63B78 if x & 1 else x >> 1
        table[i] = x
    for byte in data:
        c = (c >> 8) ^ table[(c ^ byte) & 0xFF]
    return c ^ 0xFFFFFFFF
def value_range(path):
    b = open(path, "rb").read()
    assert b[:8] == b"BRGRID02", path
    assert struct.unpack_from("<I", b, len(b) - 4)[0] == crc32c(b[:-4]), path + ": CRC-32C"
    return struct.unpack_from("<ff", b, 8 + 4 + 24)
lo, hi = value_range(f"{work}/f32.zarr/minmax/t0.grid")
want = np.load(f"{work}/f32_range.npy")
assert (np.float32(lo), np.float32(hi)) == (want[0], want[1]), ((lo, hi), want)
assert value_range(f"{work}/u16.zarr/minmax/t1.grid") == (729.0, 1457.0)
print("brickray index reads zarr-python's arrays (zstd float32 3D, raw uint16 4D)")
import zarr
from ome_zarr_models.v05.image import Image as OmeImage
g = zarr.open_group(f"{work}/f32_pyramid.zarr", mode="r")
OmeImage.from_zarr(g)
a0 = zarr.open_array(f"{work}/f32_pyramid.zarr/0", mode="r")[:]
assert (a0 == zarr.open_array(f"{work}/f32.zarr", mode="r")[:]).all()
a1 = zarr.open_array(f"{work}/f32_pyramid.zarr/1", mode="r")[:]
assert a1.shape == (15, 10, 13), a1.shape
m = a0[0:2, 0:2, 0:2].astype(np.float64).mean()
assert a1[0, 0, 0] == np.float32(m), (a1[0, 0, 0], m)
print("brickray index --levels auto turns zarr-python's array into an OME-Zarr pyramid in place")
PY
for v in "$data/fuel/fuel_64x64x64_uint8.nhdr" "$work/fuel_py.zarr" "$work/fuel_ome.zarr"; do
  n="$(basename "$v")"
  cat > "$work/$n.json" <<JSON
{"volume": {"path": "$v"}, "camera": {"eye": [150, -80, 100], "lookAt": [31.5, 31.5, 31.5], "up": [0, 0, 1], "fovy": 34},
 "image": {"width": 96, "height": 96}, "render": {"mode": "iso", "iso": {"values": [20]}}}
JSON
  "$brickray" render "$work/$n.json" -o "$work/$n.png"
done
cmp "$work/fuel_64x64x64_uint8.nhdr.png" "$work/fuel_py.zarr.png"
echo "brickray renders zarr-python's store to the same pixels as the source file"
# ome-zarr's pyramid: "full" is the source file's pixels; "auto" at a distance reads level s1
# or coarser (the stats name the levels used) and still finds the surface. (ome-zarr halves y
# and x only: level s1's voxel is 2 wide, so it serves rays from ~4600 units on at 96 px.)
sed 's/"mode": "iso"/"mode": "iso", "lod": {"mode": "full"}/' "$work/fuel_ome.zarr.json" > "$work/fuel_ome_full.json"
"$brickray" render "$work/fuel_ome_full.json" -o "$work/fuel_ome_full.png"
cmp "$work/fuel_64x64x64_uint8.nhdr.png" "$work/fuel_ome_full.png"
sed -e 's/"eye": \[150, -80, 100\]/"eye": [6000, -3200, 4000]/' -e 's/"fovy": 34/"fovy": 1.7/' "$work/fuel_ome.zarr.json" > "$work/fuel_ome_far.json"
"$brickray" render "$work/fuel_ome_far.json" -o "$work/fuel_ome_far.png" --stats > "$work/far.txt"
grep -q "levels used: 0 1" "$work/far.txt" || grep -q "levels used: 1" "$work/far.txt" || { cat "$work/far.txt"; echo "auto read no coarse level"; exit 1; }
grep -q "hits by level:.* 1: " "$work/far.txt" || { cat "$work/far.txt"; echo "no hit on level 1"; exit 1; }
echo "an OME-Zarr pyramid written by ome-zarr renders in place (full: the same pixels; auto: through its levels)"
