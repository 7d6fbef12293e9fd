// The sampled volume modes — direct volume rendering (DVR), maximum and minimum intensity
// projection (MIP, MinIP) and X-ray absorption — on top of the segment iterator, plus point
// sampling for slices.
//
// Every mode samples the trilinear interpolant at fixed positions along the ray,
// t_k = t_entry + (k + u)·Δt (u = 0.5, or a per-pixel jitter), so a sample's position depends
// on the ray alone. A sample belongs to the leaf whose segment holds its parameter and is
// interpolated in the cell of that leaf holding its position (floor, clamped to the leaf), so
// the same samples have the same values whether leaves are skipped or not. Skipping (the value
// selector: zero opacity for DVR, zero absorption for X-ray; MIP/MinIP visit the leaves from
// the most promising range down and pass every leaf and cell that cannot beat the extremum so
// far) changes which samples are taken, never their values: skipped samples contribute exactly
// nothing, so images with skipping on and off are bit-identical (tested).
#pragma once

#include <limits>
#include <memory>
#include <optional>
#include <vector>

#include "common/camera.h"
#include "common/error.h"
#include "common/scene.h"
#include "common/transfer_function.h"
#include "worker/render/brick_source.h"
#include "worker/render/index_ray.h"
#include "worker/render/prefiltered.h"
#include "worker/render/render_stats.h"
#include "worker/render/sample_kernels.h"
#include "worker/render/segment_iterator.h"
#include "worker/render/value_selector.h"

namespace brickray::render {

enum class VolumeMode { kDvr, kMip, kMinIp, kXray };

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
  bool kernels = true;         // false: no SIMD kernels, samples one at a time (their reference)
  // tricubic: every sample from the B-spline over its cell's 4³ voxels (one at a time, no
  // skipping: the grid's ranges are the trilinear cells'); mip/minip exact needs trilinear.
  FilterMode filter = FilterMode::kTrilinear;
  GradientMode gradient = GradientMode::kCell;  // dvr shading's gradient
  std::shared_ptr<const CoefficientVolume> coefficients;  // tricubic-prefiltered: the B-spline's
  RenderCache* cache = nullptr;  // optional: reuse the value selector across frames
  // dvr: the world length the transfer function's opacity is for (0: this source's smallest
  // spacing, the step unit); a coarser level of detail gets level 0's, so a sample Δt long
  // absorbs what Δt of level 0 does: α' = 1 − (1 − α)^(Δt / unit).
  double opacityUnit = 0.0;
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
  // A sample classified premultiplied (DvrClassifier: ac = a·c), the kernels' operations.
  void compositePremultiplied(const Vec3f& ac, float a) {
    color += ac * transmittance;
    transmittance *= 1.0f - a;
  }
};

// Point sampling of one time step (for slices), by the scene's filter: trilinear, or the
// tricubic B-spline over the voxels (coefficients: the prefiltered filter's).
class VolumeSampler {
 public:
  VolumeSampler(BrickSource& source, int64_t timestep, FilterMode filter = FilterMode::kTrilinear,
                std::shared_ptr<const CoefficientVolume> coefficients = nullptr);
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
  FilterMode filter_;
  std::shared_ptr<const CoefficientVolume> coefficients_;
};

class BrickCursor;

class VolumeTracer {
 public:
  static Result<VolumeTracer> create(BrickSource& source, int64_t timestep, const VolumeTracerOptions& options,
                                     std::shared_ptr<const TransferFunction> tf);
  // The value selector's range test for these options on grid g (whether a node whose values
  // lie in [lo, hi] may contribute), with the selector's cache key and what the test keeps
  // alive (the transfer function). `tf` is required for dvr.
  static ValueSelector::RangePredicate rangeTest(const VolumeTracerOptions& options,
                                                 std::shared_ptr<const TransferFunction> tf, const MinMaxGrid& g,
                                                 std::string* key = nullptr, std::shared_ptr<const void>* owner = nullptr);

  // One ray, set up once and integrated segment by segment.
  struct RayContext : IndexRay {
    double u = 0.5;  // sample offset in steps
    Vec3d worldDir{0, 0, 1};
  };
  RayContext prepare(const Ray& ray, double jitter) const;

  // Integrates the samples with ta ≤ t_k < tb (world t) into acc, in order. Segments of one
  // ray must come front to back and not overlap.
  void integrate(const RayContext& rc, double ta, double tb, RayAccumulator& acc, RenderStats& stats) const;

  // The same for a stream of n rays (neighbouring pixels, best in a coherent order) over
  // [ta[i], tb[i]) each (tb null: to the volume's exit), through SIMD lanes: each ray gets the
  // bits integrate() gives it. dvr without shading, and xray (packetsApply()).
  void integrateStream(const RayContext* rc, const double* ta, const double* tb, RayAccumulator* acc, int n,
                       RenderStats& stats) const;
  bool packetsApply() const;
  // The same for mip/minip, sampled, with skipping (extremumStreamApplies()): each ray gets the
  // extremum and depth integrate() gives it.
  void extremumStream(const RayContext* rc, const double* ta, const double* tb, RayAccumulator* acc, int n,
                      RenderStats& stats) const;
  bool extremumStreamApplies() const;

  VolumeMode mode() const { return options_.mode; }
  const VolumeTracerOptions& options() const { return options_; }
  // dvr/xray with skipping: per pixel, a lower bound of the ray parameter of any contributing
  // sample (start_bounds.h over the active leaves); empty otherwise.
  std::vector<float> startBounds(const Camera& camera) const;
  // The value selector (null without skipping).
  const ValueSelector* selector() const { return selector_.get(); }

 private:
  VolumeTracer() = default;
  template <class T, VolumeMode M>
  void walkInOrder(const RayContext& rc, double sa, double sb, RayAccumulator& acc, RenderStats& stats) const;
  template <class T, VolumeMode M>
  void walkOrdered(const RayContext& rc, double sa, double sb, RayAccumulator& acc, RenderStats& stats) const;
  // The samples [k, kEnd) of a leaf segment, or of a stretch of leaves of one brick starting
  // with it (they share seg's clamp box).
  // A ray's anchors by region (boxRay): a ray meets few regions, and mip visits its leaves out
  // of order.
  struct AnchorCache {
    static constexpr int kSize = 8;
    Vec3l region[kSize];
    BoxRay box[kSize];
    int n = 0, next = 0;
  };
  template <class T, VolumeMode M>
  void runSamples(const RayContext& rc, const LeafSegment& seg, int64_t k, int64_t kEnd, BrickCursor& cursor,
                  RayAccumulator& acc, RenderStats& stats, AnchorCache* anchors = nullptr) const;
  // The samples with s0 ≤ s_k < s1 of one leaf segment (cells seg.cellLo..seg.cellHi−1).
  template <class T, VolumeMode M>
  void leafSamples(const RayContext& rc, const LeafSegment& seg, double s0, double s1, BrickCursor& cursor,
                   RayAccumulator& acc, RenderStats& stats) const;
  // The sample indices [k, kEnd) of a leaf segment's part [s0, s1) (clipped to the box of its
  // contributing cells where the selector has one); false when there is none.
  template <class T, VolumeMode M>
  bool sampleRange(const RayContext& rc, const LeafSegment& seg, double s0, double s1, int64_t& k,
                   int64_t& kEnd) const;
  // The index of the first sample of the ray at or beyond parameter s (s_k = (k + u)·dt ≥ s).
  int64_t firstSample(const RayContext& rc, double s) const;
  // Clips [s0, s1) of a leaf segment to the box of its contributing cells (a regular leaf with
  // the selector; widened by a ten-millionth of a step, so a sample whose position rounds into
  // the box is never cut); false when nothing is left.
  template <class T>
  bool clipToContributing(const RayContext& rc, const LeafSegment& seg, double& s0, double& s1) const;
  // The same for the entry side, the exit side or both (a stretch clips its first leaf's start
  // and its last leaf's end).
  template <class T, bool kEntry, bool kExit>
  bool clipSides(const RayContext& rc, const LeafSegment& seg, double& s0, double& s1) const;
  // True when the kernels take this leaf (it lies in one brick; dvr without shading).
  bool kernelLeaf(const BrickCursor& cursor, const LeafSegment& seg) const;
  // The view's voxel at cell lo (a box's first cell).
  const uint8_t* boxVoxels(const BrickView& view, const Vec3l& lo) const;
  // The ray's sample positions for the leaf segment's samples (sample_kernels.h, BoxRay): its
  // anchor region (whose first cell is regionLo) and clamp box.
  BoxRay boxRay(const RayContext& rc, const LeafSegment& seg, Vec3l& regionLo, AnchorCache* cache = nullptr) const;
  // The cells a sample of this leaf segment is interpolated in (its cell is floor(p) clamped
  // to them): per axis, the cells of the bricks the leaf's cells lie in (one brick but for the
  // last leaf along an axis, which can straddle two), within the volume. So the samples of
  // neighbouring leaves of one brick follow one rule and can run as one stretch.
  void clampBox(const LeafSegment& seg, Vec3l& lo, Vec3l& hi) const;
  template <class T, VolumeMode M>
  void exactCells(const RayContext& rc, const LeafSegment& seg, BrickCursor& cursor, RayAccumulator& acc,
                  RenderStats& stats) const;

  // Whether a cell can contribute, from its corners: its value range against the classifier's
  // transparent stretches (dvr), μ ≤ 0 (xray), the running extremum (mip/minip).
  // Self-contained, so the cached value selector can keep a copy for its cell bits.
  struct CellTest {
    VolumeMode mode = VolumeMode::kDvr;
    std::shared_ptr<const DvrClassifier> classifier;  // dvr
    double muScale = 0.0, valueOffset = 0.0;
    // True when no sample of a cell with these corners can contribute.
    bool cannotContribute(const CellCorners& cc, const RayAccumulator& acc) const;
  };

  BrickSource* source_ = nullptr;
  int64_t timestep_ = 0;
  VolumeTracerOptions options_;
  std::shared_ptr<const TransferFunction> tf_;
  std::shared_ptr<const ValueSelector> selector_;  // with skipping
  const MinMaxGrid* grid_ = nullptr;               // with skipping
  std::shared_ptr<const DvrClassifier> classifier_;  // dvr: the transfer function per sample
  VolumeSpace space_;
  BrickType type_ = BrickType::kFloat32;
  double dt_ = 0.5;          // world step
  double invDt_ = 2.0;
  int brickShift_ = 5;  // log2 of the source's brick edge
  CellTest cellTest_;
  bool checkFinite_ = false;
};

}  // namespace brickray::render
