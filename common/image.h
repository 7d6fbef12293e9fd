// Image buffers: linear float RGBA (straight, not premultiplied) plus a depth channel.
#pragma once

#include <cstdint>

#include <algorithm>
#include <cstddef>
#include <limits>
#include <string>
#include <vector>

namespace brickray {

struct Image {
  int width = 0;
  int height = 0;
  std::vector<float> rgba;   // 4 floats per pixel, row-major from the top-left, linear colour
  std::vector<float> depth;  // 1 float per pixel: ray parameter t of the first hit, +inf on a miss
  // Optional (empty unless the render mode has one): the raw scalar result per pixel, the
  // maximum (mip), the minimum (minip) or ∫μ (xray); NaN where the ray took no sample.
  std::vector<float> value;
  // Optional (empty unless asked for: FrameOptions::normals, iso only): the world-space unit
  // normal of the first surface hit, 3 floats per pixel, NaN on a miss (`brickray study`
  // measures normal error with it).
  std::vector<float> normal;

  Image() = default;
  Image(int w, int h)
      : width(w), height(h), rgba(size_t(w) * size_t(h) * 4, 0.0f),
        depth(size_t(w) * size_t(h), std::numeric_limits<float>::infinity()) {}

  size_t pixelCount() const { return size_t(width) * size_t(height); }
  float* pixel(int x, int y) { return &rgba[(size_t(y) * size_t(width) + size_t(x)) * 4]; }
  const float* pixel(int x, int y) const { return &rgba[(size_t(y) * size_t(width) + size_t(x)) * 4]; }
  float& depthAt(int x, int y) { return depth[size_t(y) * size_t(width) + size_t(x)]; }
  float depthAt(int x, int y) const { return depth[size_t(y) * size_t(width) + size_t(x)]; }
};

// A rectangle of pixels, origin top-left.
struct PixelRect {
  int x = 0, y = 0, width = 0, height = 0;
};

// "WxH+X+Y", for messages.
inline std::string toString(const PixelRect& r) {
  return std::to_string(r.width) + "x" + std::to_string(r.height) + "+" + std::to_string(r.x) + "+" +
         std::to_string(r.y);
}

// A frame of `pixels` along one axis cut into tiles of `tileSize`: how many (the last may be
// smaller).
inline int tilesAlong(int pixels, int tileSize) { return (pixels + tileSize - 1) / tileSize; }

// The pixels of tile `tile` (row-major over the tile grid) of a width x height frame: the one
// definition the renderer, the master and the workers share.
inline PixelRect tileRect(int width, int height, int tileSize, int tile) {
  const int tilesX = tilesAlong(width, tileSize);
  const int x = (tile % tilesX) * tileSize, y = (tile / tilesX) * tileSize;
  return PixelRect{x, y, std::min(tileSize, width - x), std::min(tileSize, height - y)};
}

// Linear <-> sRGB transfer (IEC 61966-2-1), for one channel in [0, 1].
float linearToSrgb(float v);
// The 8-bit sRGB code of a linear value clamped to [0, 1] (NaN → 0): exactly
// lround(linearToSrgb(v) · 255), found among the 255 linear thresholds where the code steps
// (computed once from linearToSrgb itself) instead of a pow per value.
uint8_t linearToSrgb8(float v);
float srgbToLinear(float v);

}  // namespace brickray
