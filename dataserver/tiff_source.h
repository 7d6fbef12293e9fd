// TIFF input for ingest (OpenImageIO): a multi-page TIFF (one page per z-slice) or a folder
// of single-page TIFF slices (sorted by file name). Pages are read one at a time, so the
// volume is never held whole. Single-channel pages of uint8, int8, uint16, int16, uint32,
// int32, float32 or float64; all pages must agree in size and type. Spacing 1 (TIFF has no
// slice spacing); origin 0.
#pragma once

#include <memory>
#include <string>

#include "common/error.h"
#include "dataserver/ingest.h"

namespace brickray::ingest {

Result<std::unique_ptr<SlabSource>> tiffSource(const std::string& path);

}  // namespace brickray::ingest
