// Multiresolution stores: an OME-Zarr 0.5 image group on Zarr v3 (its root zarr.json is a
// group whose attributes.ome.multiscales[0] lists one array per level, finest first, with
// each level's scale and translation), or a plain Zarr v3 array (brickray's single-level
// store of earlier versions): one level.
//
// brickray writes pyramids as `ROOT/zarr.json` (group; attributes "ome" and "brickray") and
// one array per level `ROOT/0`, `ROOT/1`, …, each a complete brickray array (its own
// attributes.brickray placement and value range, its own minmax/ sidecar), level k+1 the mean
// of 2×2×2 voxels of level k (downsample(), below). Groups written by other tools (ome-zarr,
// any downsampling, any dataset paths) are read from their OME coordinate transformations.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/vec.h"
#include "common/volume.h"
#include "common/zarr_store.h"

namespace brickray::zarr {

struct LevelRef {
  std::string name;  // the dataset's path in the group ("0", "s1"); "" for a plain array
  std::string path;  // the array's folder
  ArrayMeta meta;
  // From the OME metadata (x, y, z; physical units per voxel and of voxel 0's centre), with
  // the multiscale's own transformations applied; set for group levels.
  bool hasOmePlacement = false;
  Vec3d scale{1, 1, 1}, translation{0, 0, 0};
};

struct Multiscale {
  std::string root;
  bool group = false;
  std::string groupAttributesJson = "{}";
  std::vector<LevelRef> levels;  // finest first
};

// Opens ROOT/zarr.json: a plain array (one level) or an OME-Zarr image group (every dataset
// of its first multiscale, each array's zarr.json). Errors name the file and the field
// ("…/zarr.json: attributes.ome.multiscales[0].datasets[1].coordinateTransformations: …").
Result<Multiscale> openMultiscale(const std::string& root);

// The levels of a group given its attributes and its datasets' array metadata (what a
// DataServer tells its clients): the same checks and placement as openMultiscale.
Result<Multiscale> describeMultiscale(const std::string& root, const std::string& groupAttributesJson,
                                      const std::vector<std::pair<std::string, ArrayMeta>>& datasets);

// attributes.ome for brickray's pyramids: axes t (when hasTime), z, y, x; dataset k at path
// "k" with scale spacing·2^k and translation spacing·(2^k − 1)/2 per axis (voxel centres of
// the 2×2×2 mean), downsampling type "mean".
std::string omeAttributes(int levels, const Vec3d& spacing, const Vec3d& origin, bool hasTime,
                          const std::string& name);

// Writes a group's zarr.json (node_type "group") with these attributes, atomically.
Status writeGroupMeta(const std::string& path, const std::string& attributesJson);

// One level up: the mean of each 2×2×2 block of a level (dims d → ceil(d / 2) per axis; a
// block at an odd far edge averages the voxels it has). Integers round half up:
// floor((2·sum + n) / (2n)) for n voxels; float32/float64 keep the mean in double, rounded
// once to the type (NaN and ±Inf propagate). Works on two slices at a time (z and z + 1,
// `next` null when z is the last slice), writing one slice of the level above.
void downsampleSlices(VoxelType type, const void* slice, const void* next, const Vec3l& dims, void* out);

// The number of levels `auto` gives: halve until every axis fits one brick of edge b.
int autoLevels(const Vec3l& dims, int64_t b);
Vec3l levelDims(const Vec3l& dims, int level);
// Level k of brickray's pyramid of a volume placed as `base`: dims halved k times, the index
// axes scaled by 2^k, voxel 0 at the centre of base's voxels [0, 2^k)³.
VolumeInfo levelInfo(const VolumeInfo& base, int k);

}  // namespace brickray::zarr
