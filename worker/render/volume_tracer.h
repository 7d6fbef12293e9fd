// The volume render modes: direct volume rendering (DVR), maximum and minimum intensity
// projection (MIP, MinIP) and X-ray absorption, plus point sampling for slices.
//
// Every mode samples the trilinear interpolant at fixed positions along the ray,
// t_k = t_entry + (k + u)·Δt (u = 0.5, or a per-pixel jitter), so a sample's position depends
// on the ray alone: splitting the ray into segments (at slices), skipping empty space and
// terminating early change which samples are taken, never where they are. Skipping uses the
// min/max grid: a sample whose leaf (or an ancestor node) cannot contribute — zero opacity
// for DVR, zero absorption for X-ray, a range not above the running maximum for MIP — is not
// taken, and the walk leaps to the node's exit. Skipped samples contribute exactly nothing,
// so images with skipping on and off are bit-identical.
#pragma once

#include <atomic>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <string>
#include <optional>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/scene.h"
#include "common/transfer_function.h"
#include "worker/render/brick_source.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/render_stats.h"

namespace brickray::render {

enum class VolumeMode { kDvr, kMip, kMinIp, kXray };

// What dvr and xray derive per (time step, transfer function or μ mapping): per grid level a
// flag "this node may contribute", and per leaf the chessboard distance (in leaves, capped at
// 255) to the nearest contributing one.
struct LeafFlags {
  std::vector<std::vector<uint8_t>> active;
  std::vector<uint8_t> distance;
  // Per contributing leaf of 8³ cells (all but the last along an axis): a bit per cell "its
  // corner range may contribute" and the box of those cells, derived the first time a ray
  // enters the leaf (threads racing on a leaf compute the same words; the ready flag
  // publishes them). A ray is clipped to the box, and a cell without its bit is passed
  // without loading its corners.
  std::vector<int32_t> slot;  // per leaf: index into the arrays below, −1 when not kept
  std::unique_ptr<std::atomic<uint8_t>[]> ready;
  std::unique_ptr<std::atomic<uint64_t>[]> bits;  // 8 words per slot
  std::unique_ptr<std::atomic<uint32_t>[]> box;   // lo.xyz | hi.xyz << 12 (offsets in the leaf), 0: empty
};

// Keeps what the volume modes derive from a scene between frames, so a camera move rebuilds
// nothing: the resolved transfer function (its max-opacity table included) while the
// transfer function and the value range stay the same, and the LeafFlags of the last (source,
// time step, mode, transfer function or μ mapping). Thread-safe. Keep one per BrickSource
// (sources are recognised by address and dimensions).
class VolumeCache {
 public:
  Result<std::shared_ptr<const TransferFunction>> transferFunction(const TransferFunctionDesc& desc, double lo,
                                                                   double hi);
  // `owner` (the transfer function whose address is part of the key) is kept alive with the
  // entry, so no later transfer function can reuse that address while the entry exists.
  std::shared_ptr<const LeafFlags> leafFlags(const BrickSource* source, int64_t timestep, const std::string& key,
                                             std::shared_ptr<const void> owner,
                                             const std::function<LeafFlags()>& build);
  int transferFunctionsBuilt() const;
  int leafFlagsBuilt() const;
  // The transfer function last handed out (null before the first).
  std::shared_ptr<const TransferFunction> currentTransferFunction() const;

 private:
  mutable std::mutex mutex_;
  TransferFunctionDesc desc_;
  double lo_ = 0, hi_ = 0;
  std::shared_ptr<const TransferFunction> tf_;
  const BrickSource* source_ = nullptr;
  Vec3l dims_{0, 0, 0};
  int64_t timestep_ = -1;
  std::string key_;
  std::shared_ptr<const void> owner_;
  std::shared_ptr<const LeafFlags> flags_;
  int tfBuilt_ = 0, flagsBuilt_ = 0;
};

struct VolumeTracerOptions {
  VolumeMode mode = VolumeMode::kDvr;
  double step = 0.5;           // sample spacing in voxels (the smallest spacing of the volume)
  double ertThreshold = 0.99;  // dvr: stop when the accumulated opacity reaches it (1: never before opaque)
  bool earlyTermination = true;  // dvr: false ignores ertThreshold (tests: equals threshold 1)
  bool shading = false;        // dvr: gradient (Blinn–Phong headlight) shading
  bool exact = false;          // mip/minip: exact extremum of the interpolant over each cell segment
  double muScale = 0.0;        // xray: μ(v) = max(0, muScale·(v − valueOffset)) per world unit
  double valueOffset = 0.0;
  bool skipping = true;        // false: take every sample (the reference for the skipping tests)
  VolumeCache* cache = nullptr;  // optional: reuse the leaf flags across frames
};

// Front-to-back accumulation of one ray, premultiplied: colour C and transmittance T. A
// layer of colour c and opacity a adds T·a·c to C and multiplies T by 1 − a.
struct RayAccumulator {
  Vec3f color{0, 0, 0};
  float transmittance = 1.0f;
  double optical = 0.0;        // xray: ∫μ so far
  float extremum = 0.0f;       // mip/minip: the running maximum (minimum)
  bool any = false;            // mip/minip: a sample was taken
  double depth = kInfDepth();  // first contributing sample (dvr, xray) or t of the extremum (mip)
  bool done = false;           // early ray termination reached
  static constexpr double kInfDepth() { return std::numeric_limits<double>::infinity(); }

  void composite(const Vec3f& c, float a) {
    color += c * (transmittance * a);
    transmittance *= 1.0f - a;
  }
};

// Trilinear point sampling of one time step (for slices, and inside the tracer).
class VolumeSampler {
 public:
  VolumeSampler(BrickSource& source, int64_t timestep);
  // The interpolated value at a world position; false when it lies outside the volume's box
  // (or a corner is not finite).
  bool valueAt(const Vec3d& world, float& value) const;

 private:
  BrickSource* source_;
  int64_t timestep_;
  Vec3d origin_;
  Mat3d worldToIndex_;
  Vec3l cellDims_;
  int brickShift_;
  BrickType type_;
};

class VolumeTracer {
 public:
  static Result<VolumeTracer> create(BrickSource& source, int64_t timestep, const VolumeTracerOptions& options,
                                     std::shared_ptr<const TransferFunction> tf);

  // One ray, set up once and integrated segment by segment.
  struct RayContext {
    bool inside = false;  // the ray meets the volume box
    double tEntry = 0.0, tExit = 0.0;  // world t of the box
    Vec3d o, d, invd;     // index space, o at the entry (parameter s = t − tEntry)
    bool moves[3];
    int step[3];
    double u = 0.5;       // sample offset in steps
    Vec3d worldDir;
  };
  RayContext prepare(const Ray& ray, double jitter) const;

  // Integrates the samples with ta ≤ t_k < tb (world t) into acc, in order. Segments of one
  // ray must come front to back and not overlap.
  void integrate(const RayContext& rc, double ta, double tb, RayAccumulator& acc, RenderStats& stats) const;

  VolumeMode mode() const { return options_.mode; }
  // dvr/xray with skipping: per pixel, a lower bound of the ray parameter of any contributing
  // sample (leafStartBounds over the contributing leaves); empty otherwise.
  std::vector<float> startBounds(const Camera& camera) const;

 private:
  VolumeTracer() = default;
  struct Walk;
  template <class T>
  void walkLeaves(const RayContext& rc, double sa, double sb, RayAccumulator& acc, RenderStats& stats) const;
  // bits (optional): the leaf's cell bits, the leaf's first cell at leafLo; lo..hi may then
  // be the box of its set cells.
  template <class T>
  void leafSamples(const RayContext& rc, const Vec3l& lo, const Vec3l& hi, double s0, double s1, RayAccumulator& acc,
                   RenderStats& stats, const std::atomic<uint64_t>* bits = nullptr, const Vec3l& leafLo = {0, 0, 0}) const;
  // True when no sample of a cell with these corners can contribute (given the running
  // extremum for mip/minip).
  bool cellCannotContribute(const CellCorners& cc, const RayAccumulator& acc) const;
  // The slot of leaf li (first cell leafLo) with its cell bits and box computed.
  template <class T>
  int32_t readySlot(int64_t li, const Vec3l& leafLo) const;
  template <class T>
  void exactCells(const RayContext& rc, const Vec3l& lo, const Vec3l& hi, double s0, double s1, RayAccumulator& acc,
                  RenderStats& stats) const;

  BrickSource* source_ = nullptr;
  const MinMaxGrid* grid_ = nullptr;
  int64_t timestep_ = 0;
  VolumeTracerOptions options_;
  std::shared_ptr<const TransferFunction> tf_;
  std::shared_ptr<const LeafFlags> flags_;  // dvr/xray with skipping
  const uint8_t* leafActive_ = nullptr;     // flags_->active[0]
  const uint8_t* leafDistance_ = nullptr;
  Vec3l leafDims_{1, 1, 1};
  struct Lookup;
  std::shared_ptr<const Lookup> lookup_;  // dvr: fast exact evaluation of the transfer function
  Vec3d origin_;
  Mat3d worldToIndex_;
  Mat3d normalMatrix_;
  Vec3l cellDims_{0, 0, 0};
  int brickShift_ = 5;
  BrickType type_ = BrickType::kFloat32;
  double dt_ = 0.5;         // world step
  float opacityExp_ = 1.0f;  // opacity correction: 1 − (1 − α)^(step in voxels)
  // dvr: the opacity is 0 at and below zeroBelow_ and at and above zeroAbove_
  float zeroBelow_ = -std::numeric_limits<float>::infinity();
  float zeroAbove_ = std::numeric_limits<float>::infinity();
  bool tfHasGaps_ = false;  // a zero-opacity point between non-zero ones
  bool perSampleCells_ = false;  // step ≥ 1 voxel: cells found per sample, not by the cell DDA
  bool checkFinite_ = false;
};

}  // namespace brickray::render
