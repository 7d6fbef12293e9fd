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
    return invalidArgument("rectangle " + std::to_string(r.width) + "x" + std::to_string(r.height) + "+" +
                           std::to_string(r.x) + "+" + std::to_string(r.y) + " is not inside the " +
                           std::to_string(image.width) + "x" + std::to_string(image.height) + " image");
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

Status decodePlanes(const void* data, size_t size, const PixelRect& r, bool hasValue, Image& image) {
  if (!inside(image, r)) return invalidArgument("tile rectangle is not inside the image");
  const size_t n = size_t(r.width) * size_t(r.height);
  auto bytes = zstdDecompress(data, size, n * floatsPerPixel(hasValue) * sizeof(float), "tile pixels");
  if (!bytes) return bytes.error();
  std::vector<float> planes(n * floatsPerPixel(hasValue));
  std::memcpy(planes.data(), bytes->data(), bytes->size());
  if (hostIsBigEndian()) swapBytes(reinterpret_cast<uint8_t*>(planes.data()), planes.size(), sizeof(float));
  if (image.depth.size() != image.pixelCount())
    image.depth.assign(image.pixelCount(), std::numeric_limits<float>::infinity());
  if (hasValue && image.value.size() != image.pixelCount())
    image.value.assign(image.pixelCount(), std::numeric_limits<float>::quiet_NaN());
  const float* rgba = planes.data();
  const float* z = rgba + n * 4;
  const float* value = z + n;
  for (int j = 0; j < r.height; ++j) {
    const size_t row = size_t(r.y + j) * size_t(image.width) + size_t(r.x);
    const size_t o = size_t(j) * size_t(r.width);
    std::memcpy(&image.rgba[row * 4], rgba + o * 4, size_t(r.width) * 4 * sizeof(float));
    std::memcpy(&image.depth[row], z + o, size_t(r.width) * sizeof(float));
    if (hasValue) std::memcpy(&image.value[row], value + o, size_t(r.width) * sizeof(float));
  }
  return okStatus();
}

}  // namespace brickray
