// Volume file headers through loadVolume (common/importer.h), the way `brickray render` and
// ingest open a file, and through the streaming layouts ingest reads slabs with (nrrdLayout +
// NrrdSlabReader, niftiLayout + NiftiSlabReader, rawLayout).
//
// Byte 0 picks the file name's extension: .nhdr, .nrrd, .nii, .nii.gz or .raw; the rest is the
// file. For .raw the rest is "NAME\n" then the voxels, NAME (letters, digits, '_' only) giving
// the name_XxYxZ_type convention. A detached NRRD header may name "data.raw", a 4096-byte file
// beside it. Files are written to a scratch folder under /dev/shm.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "common/importer.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

namespace {

constexpr const char* kExtensions[] = {".nhdr", ".nrrd", ".nii", ".nii.gz", ".raw"};
constexpr int64_t kMaxSlabBytes = 1 << 20;  // slabs read through the slab readers (the harness's bound)

void setUp() {
  std::vector<uint8_t> companion(4096);
  for (size_t i = 0; i < companion.size(); ++i) companion[i] = uint8_t(i * 31);
  fuzz::writeFile(fuzz::scratchDir() + "/data.raw", companion.data(), companion.size());
}

int64_t sliceBytes(const VolumeInfo& info) {
  const Vec3l& d = info.dims;
  if (d.x <= 0 || d.y <= 0 || d.z <= 0 || info.timesteps <= 0) return -1;
  const int64_t es = int64_t(voxelTypeSize(info.sourceType));
  if (d.x > kMaxSlabBytes / es || d.y > kMaxSlabBytes / (es * d.x)) return -1;
  return d.x * d.y * es;
}

// Ingest's path: the layout from the header alone, then the first and the last slice.
void fuzzLayouts(const std::string& path, size_t format) {
  if (format <= 1) {
    auto layout = nrrdLayout(path);
    if (!layout || !layout->streamable) return;
    const int64_t bytes = sliceBytes(layout->info);
    if (bytes < 0) return;
    NrrdSlabReader reader(*layout);
    std::vector<uint8_t> slab(static_cast<size_t>(bytes));
    (void)reader.readStored(0, 0, 1, slab.data());
    (void)reader.readStored(layout->info.timesteps - 1, layout->info.dims.z - 1, 1, slab.data());
  } else if (format <= 3) {
    auto layout = niftiLayout(path);
    if (!layout) return;
    const int64_t bytes = sliceBytes(layout->info);
    if (bytes < 0) return;
    NiftiSlabReader reader(*layout);
    std::vector<float> slab(size_t(layout->info.dims.x * layout->info.dims.y));
    (void)reader.readFloats(0, 0, 1, slab.data());
    (void)reader.readFloats(layout->info.timesteps - 1, layout->info.dims.z - 1, 1, slab.data());
  } else {
    (void)rawLayout(path, {});
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  setUp();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const size_t format = data[0] % 5;
  const uint8_t* body = data + 1;
  size_t bodySize = size - 1;
  std::string name = "volume";
  if (format == 4) {
    const void* nl = std::memchr(body, '\n', bodySize);
    const size_t n = nl ? size_t(static_cast<const uint8_t*>(nl) - body) : 0;
    std::string given;
    for (size_t i = 0; i < n && given.size() < 80; ++i) {
      const char c = char(body[i]);
      if ((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_') given += c;
    }
    if (!given.empty()) name = given;
    if (nl) {
      body += n + 1;
      bodySize -= n + 1;
    }
  }
  const std::string path = fuzz::scratchDir() + "/" + name + kExtensions[format];
  fuzz::writeFile(path, body, bodySize);
  auto volume = loadVolume(path, {});
  fuzz::note("loadVolume", volume);
  if (!volume) fuzz::check(!volume.error().message.empty(), "an import error has a message");
  fuzzLayouts(path, format);
  std::remove(path.c_str());
  return 0;
}
