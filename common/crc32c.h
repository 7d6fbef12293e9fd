// CRC-32C (Castagnoli), as Zarr v3's crc32c codec defines it (appended to a chunk, 4 bytes
// little endian) and as brickray's grid sidecars carry it: the SSE4.2 instruction where the
// CPU has it (chosen at run time), else a table.
#pragma once

#include <cstddef>
#include <cstdint>

namespace brickray {

uint32_t crc32c(const void* data, size_t size, uint32_t crc = 0);

}  // namespace brickray
