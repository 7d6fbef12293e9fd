// Image files through OpenImageIO. Kept in its own translation unit: OIIO 2.4's farmhash.h
// undefines bswap_32/64 and breaks protobuf/gRPC headers included after it (TOOLCHAIN.md).
#pragma once

#include <string>

#include "common/error.h"
#include "common/image.h"

namespace brickray {

// 8-bit sRGB PNG with straight alpha (RGBA).
Status writePng(const Image& image, const std::string& path);
// Linear float EXR with channels R, G, B, A and Z (depth, +inf on a miss), and `value` when
// the image has a value channel.
Status writeExr(const Image& image, const std::string& path);
// Reads a PNG (converted to linear float, depth left +inf) or an EXR (R, G, B, A, and Z and value if present).
Result<Image> readImage(const std::string& path);

}  // namespace brickray
