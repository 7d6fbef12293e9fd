// zstd compression of brick bytes (libzstd): the codec of the store's chunks and of peer
// fetches (bytes travel as stored, DESIGN.md).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "common/error.h"

namespace brickray {

// One zstd frame of `size` bytes at `data`, at `level` (1–22; 0 is zstd's default, 3;
// negative levels trade ratio for speed, down to ZSTD_minCLevel()), with zstd's content
// checksum, which zstdDecompress verifies.
Result<std::vector<uint8_t>> zstdCompress(const void* data, size_t size, int level);

// Decompresses one or more concatenated zstd frames, verifying each frame's content checksum
// where it has one (a mismatch is DATA_LOSS). `expectedSize` is the exact decoded size
// (a chunk's size is known from the array's metadata): anything else is DATA_LOSS. `what`
// names the data in errors (e.g. the chunk key).
Result<std::vector<uint8_t>> zstdDecompress(const void* data, size_t size, size_t expectedSize,
                                            const std::string& what);

}  // namespace brickray
