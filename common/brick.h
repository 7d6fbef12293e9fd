// Bricks of a stored volume (DESIGN.md "store"): what a Zarr store's chunks become for the
// render core, shared by the in-process store source (worker/render) and the DataServer's
// shared-memory cache (dataserver/), so both hold the same voxels, bit for bit.
//
// A store chunk holds B³ voxels; a render brick needs (B+1)³ (its B³ cells and their far
// corners). Brick b is therefore assembled in two steps, each done once per brick:
//   1. fillInterior: chunk b's voxels, converted to the brick type, into [0, B)³ of the brick;
//   2. copyFace: for each neighbour chunk n = b + e (e ∈ {0, 1}³ \ {0}), the voxels of the
//      brick's far layer (local index B on the axes where e is 1) from n's interior.
// A brick whose neighbour has only step 1 done can be finished, so each chunk is decoded once
// and the brick slots are the only copy of the data. Voxels outside the volume are 0.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/volume.h"
#include "common/multiscale.h"
#include "common/zarr_store.h"

namespace brickray {

// Voxel types a brick can hold. Values of other source types, or scaled values, are held as
// float32; integer types convert to float exactly, so every type yields the same pixels.
enum class BrickType : uint8_t { kUInt8, kUInt16, kInt16, kFloat32 };

// Bytes a reader may load past a brick's last voxel: the render core's SIMD kernels read a
// row's two x-neighbouring uint8 voxels as one 32-bit word. Every holder of brick memory (the
// in-memory volume, the store source, the DataServer's slots) allocates this much more.
constexpr size_t kBrickReadSlack = 16;

BrickType brickTypeFor(VoxelType stored);
size_t brickElementSize(BrickType t);
const char* brickTypeName(BrickType t);

// What a Zarr array holds as a volume: dims, time steps, placement and value range (from
// brickray's attributes when present), brick edge (the chunk edge) and type. Errors name the
// store and the field; arrays whose chunks are not cubes of a power-of-two edge ≥ 8 are refused.
struct StoreVolume {
  VolumeInfo info;
  zarr::VolumeLayout layout;
  int64_t brick = 0;
  BrickType type = BrickType::kFloat32;
  bool haveRange = false;  // attributes.brickray.valueRange was present
  bool placed = false;     // attributes.brickray gave the placement (axes or origin)
  double valueMin = 0.0, valueMax = -1.0;
};
Result<StoreVolume> describeStore(const zarr::ArrayMeta& meta, const std::string& path);
// Every level of a store (common/multiscale.h): describeStore of each level's array, placed by
// the OME transformations where the array has no brickray placement.
Result<std::vector<StoreVolume>> describeLevels(const zarr::Multiscale& store);

// The store's sidecar min/max grid of time step t: STORE/minmax/tN.grid.
std::string storeGridPath(const std::string& store, int64_t t);
// Time step t's grid: the sidecar when it exists and matches the volume, else computed from
// the chunks (computed is set then).
Result<MinMaxGrid> storeGrid(const zarr::ArrayReader& reader, const StoreVolume& volume, int64_t t, bool& computed);

class BrickAssembler {
 public:
  BrickAssembler(const zarr::ArrayMeta& meta, const StoreVolume& volume);

  int64_t edge() const { return brick_; }                  // B
  size_t brickBytes() const { return brickBytes_; }         // (B+1)³ elements
  BrickType type() const { return type_; }
  const Vec3l& chunkCounts() const { return counts_; }      // chunks per axis (x, y, z)
  int64_t chunksPerStep() const { return counts_.x * counts_.y * counts_.z; }
  int64_t keys() const { return chunksPerStep() * timesteps_; }
  // A chunk's key, t·chunksPerStep + linear index (x fastest), and back.
  int64_t key(int64_t t, const Vec3l& c) const { return t * chunksPerStep() + c.x + counts_.x * (c.y + counts_.y * c.z); }
  void decompose(int64_t key, int64_t& t, Vec3l& c) const;
  // The Zarr chunk index holding time step t of chunk c (time chunks of any length).
  std::vector<int64_t> chunkIndex(int64_t t, const Vec3l& c) const;
  // Step 1: chunk c of time step t, decoded (the array's chunkElements() in its type, native
  // byte order), into the brick's interior.
  void fillInterior(int64_t t, const Vec3l& c, const uint8_t* decoded, uint8_t* brick) const;
  // The chunks brick c's far layer comes from (c + e inside the chunk grid); returns how many.
  int neighbours(const Vec3l& c, Vec3l out[7]) const;
  // Step 2: zeroes the brick's far layer (voxels that no neighbour provides stay 0).
  void clearFaces(uint8_t* brick) const;
  // Step 2: brick c's far-layer voxels from neighbour n's interior.
  void copyFace(const Vec3l& c, uint8_t* brick, const Vec3l& n, const uint8_t* neighbour) const;

 private:
  int64_t brick_;
  size_t es_;
  size_t brickBytes_;
  BrickType type_;
  VoxelType stored_;
  Vec3l dims_;
  Vec3l counts_;
  int64_t timesteps_;
  bool hasTime_;
  int64_t timeChunk_;
};

}  // namespace brickray
