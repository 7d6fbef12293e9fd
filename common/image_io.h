// Image files through OpenImageIO. Kept in its own translation unit: OIIO 2.4's farmhash.h
// undefines bswap_32/64 and breaks protobuf/gRPC headers included after it (TOOLCHAIN.md).
#pragma once

#include <string>
#include <vector>

#include "common/error.h"
#include "common/image.h"

namespace brickray {

// 8-bit sRGB PNG with straight alpha (RGBA).
Status writePng(const Image& image, const std::string& path);
// The bytes of the PNG writePng writes, in memory (frames streamed to clients).
Result<std::vector<unsigned char>> encodePng(const Image& image);
// An 8-bit sRGB JPEG (no alpha) at quality 1..100, in memory.
Result<std::vector<unsigned char>> encodeJpeg(const Image& image, int quality);
// Linear float EXR with channels R, G, B, A and Z (depth, +inf on a miss), and `value` when
// the image has a value channel.
Status writeExr(const Image& image, const std::string& path);
// Reads a PNG (converted to linear float, depth left +inf) or an EXR (R, G, B, A, and Z and value if present).
Result<Image> readImage(const std::string& path);

}  // namespace brickray
