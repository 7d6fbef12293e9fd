// A worker's tile pixels as the master receives them (TileResult.pixels): decodePlanes into a
// 40x30 frame. Byte 0 is the rectangle's width, byte 1 its height (bits 0-5) and whether a
// value plane is expected (bit 7), bytes 2-3 its corner plus 2 (some rectangles are empty or
// reach past the frame, which must be refused); the rest are the zstd bytes.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "common/tile_planes.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

namespace {

constexpr int kFrameW = 40, kFrameH = 30;

void writeSeeds() {
  if (!fuzz::wantSeeds()) return;
  for (bool value : {false, true}) {
    Image image(kFrameW, kFrameH);
    for (size_t i = 0; i < image.rgba.size(); ++i) image.rgba[i] = float(i % 17) / 16.0f;
    for (size_t i = 0; i < image.depth.size(); ++i) image.depth[i] = float(i % 5);
    if (value) image.value.assign(image.pixelCount(), 0.25f);
    const PixelRect r{3, 2, 16, 9};
    auto planes = encodePlanes(image, r, 1);
    fuzz::check(planes.ok(), "encodePlanes");
    std::vector<uint8_t> seed = {uint8_t(r.width), uint8_t(r.height | (value ? 0x80 : 0)), uint8_t(r.x + 2),
                                 uint8_t(r.y + 2)};
    seed.insert(seed.end(), planes->begin(), planes->end());
    fuzz::writeSeed(value ? "tile_value" : "tile_rgba_z", seed);
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  writeSeeds();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 4) return 0;
  PixelRect r;
  r.width = data[0] % 48;  // 0 (empty) to 47 (wider than the frame)
  r.height = (data[1] & 0x3f) % 36;
  const bool hasValue = (data[1] & 0x80) != 0;
  r.x = data[2] % 44 - 2;  // −2 to 41: some corners outside
  r.y = data[3] % 34 - 2;
  Image image(kFrameW, kFrameH);
  fuzz::note("decodePlanes", decodePlanes(data + 4, size - 4, r, hasValue, image));
  fuzz::check(image.rgba.size() == image.pixelCount() * 4 && image.depth.size() == image.pixelCount(),
              "the frame keeps its size");
  return 0;
}
