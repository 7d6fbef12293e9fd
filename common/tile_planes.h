// Image rectangles as bytes, for tiles sent from workers to the master and raw frames sent
// to clients: float32 little-endian planes over the rectangle's rows — RGBA (4 per pixel,
// interleaved), then Z, then the value channel when present — in one zstd frame. Lossless:
// a frame composed from tiles equals the frame rendered in one piece, bit for bit.
#pragma once

#include <cstdint>
#include <vector>

#include "common/error.h"
#include "common/image.h"

namespace brickray {

// The rectangle `r` of `image` (inside it) as planes; `level` is the zstd level (1: fast).
Result<std::vector<uint8_t>> encodePlanes(const Image& image, const PixelRect& r, int level = 1);
// Planes of a width x height rectangle, decompressed and checked, in host byte order; not yet
// placed in an image (the master checks a tile's bytes before it accepts the tile).
struct DecodedPlanes {
  int width = 0, height = 0;
  bool hasValue = false;
  std::vector<uint8_t> bytes;
};
// `hasValue` says whether the bytes carry a value plane. Errors (DATA_LOSS) when the bytes do
// not decode to exactly a width x height rectangle.
Result<DecodedPlanes> decompressPlanes(const void* data, size_t size, int width, int height, bool hasValue);
// Writes the planes into `image` with their top-left corner at (x, y); the rectangle must be
// inside the image. A value plane sizes image.value to the image if it is empty.
void placePlanes(const DecodedPlanes& planes, int x, int y, Image& image);
// Both: planes made by encodePlanes into rectangle `r` of `image`.
Status decodePlanes(const void* data, size_t size, const PixelRect& r, bool hasValue, Image& image);

}  // namespace brickray
