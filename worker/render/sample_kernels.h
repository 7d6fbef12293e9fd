// The SIMD kernels of the sampled volume modes (Highway, dispatched at run time to the best
// target the CPU has: AVX-512, AVX2, SSE4 or scalar). A kernel takes one ray's run of samples
// inside one leaf: the trilinear interpolant across lanes (lanes are consecutive samples), the
// DVR transfer function across lanes, then what depends on the order of the samples —
// compositing and early termination, the running extremum and its depth, the optical depth —
// over the batch in order.
//
// Bit for bit: every lane performs the operations of the scalar formulas (volume_tracer.cpp's
// one-sample path, DvrClassifier::classifyOne) in the same order, and the build has no FMA
// contraction, so a sample's value does not depend on the target, the batch or the lane.
#pragma once

#include <cstdint>
#include <vector>

#include "common/transfer_function.h"
#include "common/vec.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

// One leaf's samples of one ray: the brick view holding the leaf, the ray in index space, the
// leaf's cells. Sample k sits at o + d·((k + u)·dt) and is interpolated in the cell of [lo, hi)
// holding it (floor, clamped to the leaf).
struct SampleRun {
  const uint8_t* voxels = nullptr;  // the view's voxel 0 (at first), any alignment
  BrickType type = BrickType::kFloat32;
  int32_t strideY = 0, strideZ = 0;  // in voxels
  int32_t first[3] = {0, 0, 0};      // the view's firstVoxel
  int32_t lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
  double o[3] = {0, 0, 0}, d[3] = {0, 0, 0};
  double u = 0.5, dt = 1.0;
};

// What a run reads and updates of the ray's accumulation (RayAccumulator, volume_tracer.h).
struct RunState {
  // in
  double tEntry = 0.0;       // world t of the sample parameter s = 0
  bool checkFinite = false;  // skip samples whose value is NaN or ±Inf
  bool early = false;        // dvr: stop when transmittance <= ertT
  float ertT = 0.0f;
  float opacityExp = 0.0f;   // dvr, raw α (DvrClassifier::rawAlpha): correct it with this exponent
  bool isMax = true;         // mip (else minip)
  double muScale = 0.0, valueOffset = 0.0;  // xray
  // in and out
  Vec3f color{0, 0, 0};
  float transmittance = 1.0f;
  double depth = 0.0;  // +inf until the first contribution
  bool done = false;
  float extremum = 0.0f;
  bool any = false;
  double optical = 0.0;
  int64_t taken = 0;  // samples with a finite value
};

// A transfer function's opacity and colour as one piecewise-linear function over the union of
// their points (exact: the same lines, evaluated per merged segment), with the opacity
// corrected for the step, 1 − (1 − α)^e: in the kernels for e = 1, 1/2, 1/4 (square roots), 2
// and 4 (squares: coarser levels of detail);
// for other steps α stays raw (rawAlpha()) and the caller corrects it.
class DvrClassifier {
 public:
  DvrClassifier(const TransferFunction& tf, float opacityExponent);
  bool rawAlpha() const { return raw_; }
  // One value, with the kernels' operations: opacity (0 for NaN) and linear colour.
  void classifyOne(float v, float& a, Vec3f& rgb) const;

  struct Tables {
    float x0 = 0, xn = 0, scale = 0;  // bins over [x0, xn]
    std::vector<int32_t> binSegment;  // per bin: a segment at or before the first its values fall in
    std::vector<float> x, invWidth;   // per segment: start and 1/width (0 for a step); x has one more
    std::vector<float> y[4], dy[4];   // per segment and channel (a, r, g, b): start value and rise
    // The same padded to 32 entries, for lookups from registers when x has at most 32 entries.
    std::vector<float> regX, regInvWidth, regY[4], regDy[4];
    float first[4] = {0, 0, 0, 0}, last[4] = {0, 0, 0, 0};  // values below x0 and from xn on
    // 0: α as is; 1: 1 − √(1 − α); 2: 1 − √√(1 − α); 3: 1 − (1 − α)²; 4: 1 − (1 − α)⁴
    int exponent = 0;
  };
  const Tables& tables() const { return t_; }

 private:
  Tables t_;
  bool raw_ = false;
};

// Rays streamed through SIMD lanes (lanes are rays): each lane holds one ray's run of samples
// in one leaf, in its own brick view; the kernel steps every lane that has samples left, in
// lockstep, and returns as soon as `refill` lanes or more have none (their run ended, or their
// ray terminated), so the caller gives those lanes their next run — the next leaf of the same
// ray, or a new ray. A lane's samples get exactly the operations dvrRun gives them.
constexpr int kPacketLanes = 8;
struct StreamLanes {
  const uint8_t* base = nullptr;  // the lanes' views lie within ±2^30 bytes of it
  BrickType type = BrickType::kFloat32;
  double dt = 1.0;
  bool checkFinite = false, early = false;
  float ertT = 0.0f, opacityExp = 0.0f;  // as RunState's
  // Per lane: the view (voxel 0 at base + org elements, strides in elements, firstVoxel), the
  // leaf's cells as doubles [lo, hiM1], the ray, its samples [k, kEnd).
  int32_t org[kPacketLanes] = {}, strideY[kPacketLanes] = {}, strideZ[kPacketLanes] = {};
  int32_t first[3][kPacketLanes] = {};
  double lo[3][kPacketLanes] = {}, hiM1[3][kPacketLanes] = {};
  double o[3][kPacketLanes] = {}, d[3][kPacketLanes] = {}, u[kPacketLanes] = {}, tEntry[kPacketLanes] = {};
  int32_t k[kPacketLanes] = {}, kEnd[kPacketLanes] = {};  // k == kEnd: nothing left in this run
  // Per lane, in and out: the ray's accumulation (RunState's dvr fields).
  float color[3][kPacketLanes] = {}, transmittance[kPacketLanes] = {};
  double depth[kPacketLanes] = {};
  uint32_t done = 0;  // lanes whose ray reached early termination
  int64_t taken = 0;
};

// Steps the lanes as above (refill in 1..kPacketLanes). Reads up to kBrickReadSlack bytes past
// a cell's last corner; idle lanes read a live lane's first cell.
void dvrStream(StreamLanes& lanes, const DvrClassifier& tf, int refill);

// The samples k .. kEnd−1 of a run, accumulated into st front to back (dvr stops at early
// termination). Reads up to kBrickReadSlack bytes past a cell's last corner (brick_source.h).
void dvrRun(const SampleRun& run, const DvrClassifier& tf, int64_t k, int64_t kEnd, RunState& st);
void extremumRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st);  // mip / minip
void xrayRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st);

}  // namespace brickray::render
