// The on-disk store (DESIGN.md): a Zarr v3 array per dataset, shape (T, Z, Y, X), chunk
// (1, B, B, B) = one brick, codecs `bytes` (little endian) then optionally `zstd`, written and
// read by brickray and readable by any Zarr v3 implementation (zarr-python 3 in the tests).
//
// Follows the Zarr v3 core specification: array metadata in `zarr.json` (zarr_format 3,
// node_type "array", regular chunk grid, default chunk-key encoding "c/…" with "/"), chunks
// in C order (x fastest: the storage order of raw/NRRD/NIfTI), edge chunks padded to the full
// chunk shape with the fill value, a missing chunk meaning "all fill value".
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <functional>

#include "common/error.h"
#include "common/minmax_grid.h"
#include "common/volume.h"

namespace brickray::zarr {

struct ArrayMeta {
  std::vector<int64_t> shape;       // e.g. (T, Z, Y, X)
  std::vector<int64_t> chunkShape;  // same rank
  VoxelType dataType = VoxelType::kUInt8;
  double fillValue = 0.0;
  bool zstd = true;      // codecs: bytes [+ zstd] [+ crc32c]
  // A crc32c codec last (Zarr v3: the CRC-32C of the bytes before it, appended as 4 bytes
  // little endian), checked on every read. brickray writes it on raw (uncompressed) chunks;
  // zstd chunks carry zstd's own content checksum (configuration.checksum true).
  bool crc32c = false;
  bool zstdChecksum = true;
  int zstdLevel = 3;
  bool bigEndian = false;  // the bytes codec's endian (multi-byte types)
  std::vector<std::string> dimensionNames;  // optional
  std::string attributesJson = "{}";        // the "attributes" object, as JSON text

  size_t elementSize() const { return voxelTypeSize(dataType); }
  int64_t chunkElements() const;
  // Chunks along each dimension (ceil(shape / chunk)).
  std::vector<int64_t> chunkCounts() const;
};

// The metadata as zarr.json text, and back. Parsing checks every field the reader relies on
// and names the file and the field in errors ("…/zarr.json: codecs[1]: codec 'blosc' is not
// supported (supported: bytes, zstd)").
std::string arrayMetaJson(const ArrayMeta& meta);
Result<ArrayMeta> parseArrayMeta(const std::string& jsonText, const std::string& where);

// Writes a file under a temporary name and renames it into place (no half-written file is
// ever seen under `path`).
Status writeFileAtomically(const std::string& path, const void* data, size_t size);

// "c/0/1/2/3": the default chunk-key encoding with separator "/".
std::string chunkKey(const std::vector<int64_t>& index);

// Writes an array: chunks first, the metadata last (written to a temporary name and renamed),
// so an interrupted write never leaves a store that looks complete.
class ArrayWriter {
 public:
  // Creates (or refuses, when not empty) the folder `path`.
  static Result<ArrayWriter> create(const std::string& path, ArrayMeta meta);
  const ArrayMeta& meta() const { return meta_; }
  // One chunk's elements, C order, native byte order, exactly chunkElements() of them.
  Status writeChunk(const std::vector<int64_t>& index, const void* data);
  // writeChunk in two steps: encode() is const and thread-safe (chunks can be compressed in
  // parallel), writeEncoded() stores the result.
  Result<std::vector<uint8_t>> encode(const void* data) const;
  Status writeEncoded(const std::vector<int64_t>& index, const std::vector<uint8_t>& stored);
  // Writes zarr.json (with the attributes as they are now); the store is complete after it.
  Status finish();
  void setAttributesJson(std::string json) { meta_.attributesJson = std::move(json); }
  // Chunk bytes written so far (as stored).
  int64_t bytesWritten() const { return bytesWritten_; }

 private:
  ArrayWriter() = default;
  std::string path_;
  ArrayMeta meta_;
  int64_t bytesWritten_ = 0;
};

class ArrayReader {
 public:
  // Opens path/zarr.json. Errors name the file.
  static Result<ArrayReader> open(const std::string& path);
  const ArrayMeta& meta() const { return meta_; }
  const std::string& path() const { return path_; }
  // The chunk as stored (after every codec, i.e. zstd bytes): what peers exchange. Empty with
  // ok status when the chunk does not exist (all fill value).
  Result<std::vector<uint8_t>> readEncoded(const std::vector<int64_t>& index) const;
  // Decodes stored bytes into chunkElements() elements in native byte order; `key` names the
  // chunk in errors. Empty input gives the fill value.
  Result<std::vector<uint8_t>> decode(const std::vector<uint8_t>& encoded, const std::string& key) const;
  // readEncoded + decode.
  Result<std::vector<uint8_t>> readChunk(const std::vector<int64_t>& index) const;

 private:
  ArrayReader() = default;
  std::string path_;
  ArrayMeta meta_;
};

// The volume an array holds: (Z, Y, X) is one time step, (T, Z, Y, X) several (any chunk
// shape); dims x, y, z and the time step count. Errors name the store.
struct VolumeLayout {
  Vec3l dims{0, 0, 0};
  int64_t timesteps = 1;
  bool hasTime = false;  // 4D
};
Result<VolumeLayout> volumeLayout(const ArrayMeta& meta, const std::string& where);

// Time step t's voxels, slices [z0, z0 + n) (x fastest), in the array's type: read from the
// chunks that hold them. out holds n·X·Y elements.
Status readSlices(const ArrayReader& reader, int64_t t, int64_t z0, int64_t n, void* out);

// Time step t's multi-level min/max grid, from the chunks one chunk row at a time (the same
// grid as MinMaxGrid::build over the whole step). progress(done, all) per chunk row.
Result<MinMaxGrid> computeGrid(const ArrayReader& reader, int64_t t,
                               const std::function<void(int64_t, int64_t)>& progress = {});

// Feeds n slices of `type` elements to a grid builder, one slice converted to float at a time.
void addSlicesOfType(MinMaxGrid::Builder& b, VoxelType type, const void* data, int64_t z0, int64_t n, int64_t plane,
                     std::vector<float>& scratch);

}  // namespace brickray::zarr
