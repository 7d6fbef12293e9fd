// The iso-surface tracer (hierarchical traversal of the min/max grid, per-cell intersection)
// and the frame renderer of every mode: iso-surfaces, the volume modes of volume_tracer.h
// and slices, Blinn–Phong shading, and the multithreaded tile loop.
//
// Every pixel is a pure function of the scene and the volume: the result does not depend on
// tile size, thread count or tile order (tests check bit equality).
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/image.h"
#include "common/scene.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/render_stats.h"
#include "worker/render/volume_tracer.h"

namespace brickray::render {

struct IsoHit {
  bool hit = false;
  double t = 0.0;       // world units along the normalised ray direction
  int surface = -1;     // index into the iso-values
  Vec3d normal{0, 0, 0};  // world space, unit, facing the ray (only when normals are requested)
};

// Per-node flags "the range may contain an iso-value", all levels, derived from the grid on
// the first ray that needs them (a byte load per node test instead of a range compare).
// Also, per leaf, the chessboard distance (in leaves, capped at 255) to the nearest active
// leaf: a ray in a leaf at distance k ≥ 2 leaps out of the cube of 2k−1 leaves around it,
// all of them inactive, in one step (proximity clouds, Cohen & Sheffer 1994).
//
// Inside active leaves, cells are tested through a bit per cell ("the corner range may
// contain an iso-value", exactly the test visitCell makes), kept per aligned block of 8³
// cells and computed the first time a ray enters the block: a rejected cell then costs a
// bit test instead of eight voxel loads.
struct IsoTraversalData {
  std::once_flag once;
  std::vector<std::vector<uint8_t>> levels;
  std::vector<uint8_t> leafDistance;
  Vec3l blockDims{0, 0, 0};
  std::vector<int32_t> blockSlot;                   // per block: slot in blockBits, −1 if inactive
  std::unique_ptr<std::atomic<uint8_t>[]> blockReady;  // per slot
  std::unique_ptr<std::atomic<uint64_t>[]> blockBits;  // 8 words per slot
  // Per slot, the box of its set cells as offsets in the block, packed lo.xyz | hi.xyz << 12
  // (4 bits each, hi exclusive; 0 when no bit is set); written before blockReady.
  std::unique_ptr<std::atomic<uint32_t>[]> blockBox;
};

// Keeps the IsoTraversalData of the last (source, time step, iso-values) between frames, so a
// camera move reuses it and only a new iso-value or time step derives it again. Thread-safe.
// Keep one cache per BrickSource and drop it with its source: the source is recognised by its
// address (and its dimensions, as a guard), so a new source at a freed address would alias.
class TraversalCache {
 public:
  std::shared_ptr<IsoTraversalData> get(const BrickSource* source, int64_t timestep, const std::vector<float>& iso);

 private:
  std::mutex mutex_;
  const BrickSource* source_ = nullptr;
  Vec3l dims_{0, 0, 0};
  int64_t timestep_ = -1;
  std::vector<float> iso_;
  std::shared_ptr<IsoTraversalData> data_;
};

struct TracerOptions {
  IsoMethod method = IsoMethod::kMarmitt;
  bool useHierarchy = true;  // false: walk every cell along the ray (the brute-force reference)
  bool computeNormals = true;
  TraversalCache* cache = nullptr;  // optional: reuse derived traversal data across frames
};

// Traces rays against the iso-surfaces of one time step. Immutable after construction and
// reentrant: one tracer serves all render threads of a frame.
class IsoTracer {
 public:
  static constexpr int kMaxSurfaces = 16;

  static Result<IsoTracer> create(BrickSource& source, int64_t timestep, const std::vector<double>& isoValues,
                                  const TracerOptions& options);

  // tMin: a lower bound of the ray parameter of any hit (from startBounds); the walk starts
  // there, +inf skips the ray. The pixels are the same as with tMin = 0.
  IsoHit trace(const Ray& ray, RenderStats& stats, double tMin = 0.0) const;

  // Per pixel (row-major, camera.width() x camera.height()), a lower bound of the ray parameter
  // of any hit: the least depth of the active leaves whose projected box covers the pixel,
  // +inf where none does. Projects the boxes of the active leaves; conservative by a pixel.
  // Builds the grid (the caller asks only when some ray can enter the volume). Hierarchy only.
  std::vector<float> startBounds(const Camera& camera) const;
  // True when some pixel's ray of the camera can enter the volume's box.
  bool volumeInView(const Camera& camera) const;

 private:
  IsoTracer() = default;
  struct RayState;
  // The walk, instantiated per brick voxel type T.
  template <class T>
  bool walkLevel(RayState& rs, int level, const Vec3l& node, double t0, double t1) const;
  template <class T>
  bool walkLeaves(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const;
  template <class T>
  bool visitActiveLeaf(RayState& rs, const Vec3l& leaf, double t0, double t1) const;
  template <class T>
  bool walkCells(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const;
  template <class T>
  bool visitCell(RayState& rs, const Vec3l& c, double t0, double t1, bool bitSet) const;
  // The slot of an active block, its cell bits computed on first use.
  template <class T>
  int32_t readyBlockSlot(RayState& rs, const Vec3l& block) const;
  template <class T>
  bool walk(RayState& rs) const;
  template <class T>
  void computeBlockBits(RayState& rs, const Vec3l& block, int32_t slot) const;
  bool cornersMayHit(const CellCorners& cc, bool checkFinite, float& mn, float& mx) const;

  const IsoTraversalData& activeNodes(const MinMaxGrid& grid) const;

  std::shared_ptr<IsoTraversalData> active_;
  BrickSource* source_ = nullptr;
  BrickType brickType_ = BrickType::kFloat32;
  int64_t timestep_ = 0;
  float iso_[kMaxSurfaces] = {};
  int isoCount_ = 0;
  TracerOptions options_;
  Vec3d origin_;
  Mat3d worldToIndex_;
  Mat3d normalMatrix_;  // (index→world)^-T: maps index-space gradients to world space
  Vec3l cellDims_{0, 0, 0};
  int64_t brickCells_ = 32;
  int brickShift_ = 5;
  double minCellT_ = 1.0;  // smallest cell edge in world units (refinement tolerance scale)
};

struct FrameOptions {
  int tileSize = 16;
  bool useHierarchy = true;  // false: no space skipping (iso: the brute-force cell walk)
  TraversalCache* cache = nullptr;  // optional, kept by the caller across frames (iso)
  VolumeCache* volumeCache = nullptr;  // optional, kept by the caller across frames (volume modes)
  bool earlyTermination = true;     // false: dvr ignores render.dvr.ertThreshold (tests)
};

struct FrameResult {
  Image image;
  RenderStats stats;
  double renderSeconds = 0.0;
};

// One frame's immutable render context: camera, the mode's tracer, transfer function,
// slices. renderTile() may be called for the tiles in any order, from any thread, each tile
// at most once per image; the pixels do not depend on the order or the thread.
class FrameRenderer {
 public:
  static Result<FrameRenderer> create(const Scene& scene, BrickSource& source, const FrameOptions& options);

  int tileCount() const { return tilesX_ * tilesY_; }
  int width() const { return width_; }
  int height() const { return height_; }
  // True when the mode writes a value channel (mip, minip, xray): the image passed to
  // renderTile() then needs image.value sized to the pixel count.
  bool hasValueChannel() const { return valueChannel_; }
  // An image of the frame's size, with a value channel when the mode has one.
  Image makeImage() const;
  // Renders tile `tile` (row-major over the tile grid) into image (width() x height()).
  void renderTile(int tile, Image& image, RenderStats& stats) const;

 private:
  explicit FrameRenderer(Camera camera) : camera_(std::move(camera)) {}
  struct Layer;
  void renderPixel(int x, int y, Image& image, RenderStats& stats) const;
  int sliceLayers(const Ray& ray, Layer* layers) const;
  void writePixel(int x, int y, Image& image, const Vec3f& color, float transmittance, double depth, bool opaqueBackground) const;

  Camera camera_;
  std::string mode_;
  std::optional<IsoTracer> iso_;
  std::optional<VolumeTracer> volume_;
  std::optional<VolumeSampler> sampler_;  // slices
  std::shared_ptr<const TransferFunction> tf_;
  struct Plane {
    Vec3d point, normal;
    float opacity;
  };
  std::vector<Plane> slices_;
  std::vector<float> startBounds_;  // iso, dvr, xray: per pixel, empty without the hierarchy
  std::vector<Vec3f> colors_;       // iso
  std::vector<float> isoOpacity_;   // iso
  bool isoOpaque_ = true;           // every iso-surface opaque: the first hit is the pixel
  double isoEpsilon_ = 1e-4;        // iso: the next layer starts this far (world) past a hit
  bool mipOpacityFromTf_ = false;   // mip/minip: layer opacity from the transfer function
  bool jitter_ = false;
  bool valueChannel_ = false;
  float background_[4] = {0, 0, 0, 1};
  bool shading_ = true;
  int width_ = 0, height_ = 0, tileSize_ = 16, tilesX_ = 0, tilesY_ = 0;
};

// Renders the scene into an image, tiles in parallel on the current oneTBB
// arena (the caller bounds the thread count with a tbb::task_arena).
Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options);

}  // namespace brickray::render
