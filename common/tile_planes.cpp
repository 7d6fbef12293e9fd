#include "common/tile_planes.h"

#include <cstring>
#include <limits>
#include <string>

#include "common/byte_order.h"
#include "common/zstd_codec.h"

namespace brickray {
namespace {

size_t floatsPerPixel(bool hasValue) { return hasValue ? 6 : 5; }

bool inside(const Image& image, const PixelRect& r) {
  return r.x >= 0 && r.y >= 0 && r.width > 0 && r.height > 0 && r.x + r.width <= image.width &&
         r.y + r.height <= image.height;
}

}  // namespace

Result<std::vector<uint8_t>> encodePlanes(const Image& image, const PixelRect& r, int level) {
  if (!inside(image, r))
    return invalidArgument("rectangle " + toString(r) + " is not inside the " + std::to_string(image.width) + "x" +
                           std::to_string(image.height) + " image");
  const bool hasValue = !image.value.empty();
  const size_t n = size_t(r.width) * size_t(r.height);
  std::vector<float> planes(n * floatsPerPixel(hasValue));
  float* rgba = planes.data();
  float* z = rgba + n * 4;
  float* value = z + n;
  for (int j = 0; j < r.height; ++j) {
    const size_t row = size_t(r.y + j) * size_t(image.width) + size_t(r.x);
    const size_t o = size_t(j) * size_t(r.width);
    std::memcpy(rgba + o * 4, &image.rgba[row * 4], size_t(r.width) * 4 * sizeof(float));
    for (int i = 0; i < r.width; ++i)
      z[o + size_t(i)] = image.depth.empty() ? std::numeric_limits<float>::infinity() : image.depth[row + size_t(i)];
    if (hasValue) std::memcpy(value + o, &image.value[row], size_t(r.width) * sizeof(float));
  }
  if (hostIsBigEndian()) swapBytes(reinterpret_cast<uint8_t*>(planes.data()), planes.size(), sizeof(float));
  return zstdCompress(planes.data(), planes.size() * sizeof(float), level);
}

Result<DecodedPlanes> decompressPlanes(const void* data, size_t size, int width, int height, bool hasValue) {
  if (width < 1 || height < 1) return invalidArgument("an empty rectangle has no planes");
  const size_t n = size_t(width) * size_t(height);
  auto bytes = zstdDecompress(data, size, n * floatsPerPixel(hasValue) * sizeof(float), "tile pixels");
  if (!bytes) return bytes.error();
  if (hostIsBigEndian()) swapBytes(bytes->data(), bytes->size() / sizeof(float), sizeof(float));
  return DecodedPlanes{width, height, hasValue, std::move(bytes).value()};
}

void placePlanes(const DecodedPlanes& p, int x, int y, Image& image) {
  if (image.depth.size() != image.pixelCount())
    image.depth.assign(image.pixelCount(), std::numeric_limits<float>::infinity());
  if (p.hasValue && image.value.size() != image.pixelCount())
    image.value.assign(image.pixelCount(), std::numeric_limits<float>::quiet_NaN());
  const size_t n = size_t(p.width) * size_t(p.height), rowBytes = size_t(p.width) * sizeof(float);
  const uint8_t* rgba = p.bytes.data();
  const uint8_t* z = rgba + n * 4 * sizeof(float);
  const uint8_t* value = z + n * sizeof(float);
  for (int j = 0; j < p.height; ++j) {
    const size_t row = size_t(y + j) * size_t(image.width) + size_t(x);
    const size_t o = size_t(j) * rowBytes;
    std::memcpy(&image.rgba[row * 4], rgba + o * 4, rowBytes * 4);
    std::memcpy(&image.depth[row], z + o, rowBytes);
    if (p.hasValue) std::memcpy(&image.value[row], value + o, rowBytes);
  }
}

Status decodePlanes(const void* data, size_t size, const PixelRect& r, bool hasValue, Image& image) {
  if (!inside(image, r)) return invalidArgument("tile rectangle is not inside the image");
  auto planes = decompressPlanes(data, size, r.width, r.height, hasValue);
  if (!planes) return planes.error();
  placePlanes(*planes, r.x, r.y, image);
  return okStatus();
}

}  // namespace brickray
