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
// Writes planes made by encodePlanes into rectangle `r` of `image`. `hasValue` says whether
// the bytes carry a value plane (image.value is then sized to the image if empty). Errors
// (DATA_LOSS) when the bytes do not decode to exactly that rectangle.
Status decodePlanes(const void* data, size_t size, const PixelRect& r, bool hasValue, Image& image);

}  // namespace brickray
