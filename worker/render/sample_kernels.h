// The SIMD kernels of the sampled volume modes (Highway, dispatched at run time to the best
// target the CPU has: AVX-512, AVX2, SSE4 or scalar). A run kernel takes one ray's run of
// samples inside one brick: the trilinear interpolant across lanes (lanes are consecutive
// samples), the DVR classification across lanes, then what depends on the order of the
// samples — compositing and early termination, the running extremum and its depth, the
// optical depth — over the batch in order. The stream kernel takes runs of many rays at once
// (lanes are rays).
//
// Bit for bit: every lane performs the operations of the scalar formulas (volume_tracer.cpp's
// one-sample path, DvrClassifier::classifyOne) in the same order, and the build has no FMA
// contraction, so a sample's value does not depend on the target, the batch or the lane.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "common/transfer_function.h"
#include "common/vec.h"
#include "worker/render/brick_source.h"

namespace brickray::render {

// Where a sample sits and what it reads (the render core's one rule for the sampled modes,
// every path and target):
// - Position: in float, relative to the first cell of the sample's anchor region (the 64³
//   cells holding its leaf's first cell; the last region along an axis reaches to the volume's
//   end), stepped from an anchor sample kA,
//     p = pA + float(k − kA)·dF   (per axis, a product then a sum, each rounded),
//   with pA the anchor's position and dF the step d·dt, each computed once in double and
//   rounded. The anchor is the ray's first sample at or beyond where it enters the region
//   (anchorOf), a function of the ray and the region alone. Positions are within 2.1·10⁻⁵
//   voxel of the exact o + d·s (regions of at most 79 cells: the last region's leaf).
// - Cell: floor(p), clamped to a box of cells around the sample's leaf (its brick, so the
//   view holds every cell the rule reads); local coordinates p − cell clamped to [0, 1] and
//   rounded to a multiple of kLocalQuantum.
// - Value: the trilinear interpolant with lerps a·(1 − t) + b·t, exact at t = 0 and t = 1.
// A sample whose float position rounds across a face of its leaf (within 2.1·10⁻⁵ of it) has
// that axis' local coordinate rounded to 0 or 1 from whichever side's cell is read, so its value
// is the same bilinear interpolation of the face's voxels either way: a sample's value depends
// on the ray, the region and k alone — not on the clamp box (the brick size), the tile, the
// packet, the lane, the stretch, or whether the walk skips — and lies within the value range of
// its leaf's voxels (what skipping relies on).
struct BoxRay {
  float pA[3] = {0, 0, 0};  // the anchor sample's position, relative to the region's first cell
  float dF[3] = {0, 0, 0};  // the step between samples
  int64_t kA = 0;           // the anchor sample's index
  int32_t lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};  // the clamp box's first and last cell (relative)
};
constexpr int kAnchorShift = 6;  // anchor regions of 64³ cells
// Local coordinates are multiples of 2^-12: a position error of 2.1·10⁻⁵ across a face rounds
// to the face (half a quantum is 1.2·10⁻⁴, a margin of 5.8).
constexpr float kLocalQuantum = 1.0f / 4096.0f;

inline float quantizeLocal(float f) { return std::nearbyint(f * 4096.0f) * kLocalQuantum; }

// The cell (relative to the region) and local coordinates of sample k: the rule above, scalar.
inline void boxSample(const BoxRay& b, int64_t k, int32_t cell[3], float f[3]) {
  const float j = float(int32_t(k - b.kA));
  for (int a = 0; a < 3; ++a) {
    const float p = b.pA[a] + j * b.dF[a];
    int32_t c = int32_t(p);
    c -= float(c) > p ? 1 : 0;  // floor
    c = c < b.lo[a] ? b.lo[a] : c > b.hi[a] ? b.hi[a] : c;
    const float fl = p - float(c);
    cell[a] = c;
    f[a] = quantizeLocal(fl < 0.0f ? 0.0f : fl > 1.0f ? 1.0f : fl);
  }
}

// The interpolation of the sampled modes: lerps exact at both ends.
inline float lerpExact(float a, float b, float t) { return a * (1.0f - t) + b * t; }
inline float trilinearSample(const float v[8], const float f[3]) {
  const float x00 = lerpExact(v[0], v[1], f[0]), x10 = lerpExact(v[2], v[3], f[0]);
  const float x01 = lerpExact(v[4], v[5], f[0]), x11 = lerpExact(v[6], v[7], f[0]);
  return lerpExact(lerpExact(x00, x10, f[1]), lerpExact(x01, x11, f[1]), f[2]);
}

// One ray's run of samples in one brick: the view's voxels addressed from the anchor region's
// first cell, the ray's positions in the region, its samples [k, kEnd) (the caller's).
struct SampleRun {
  const uint8_t* voxels = nullptr;  // where the region's first cell would be (only cells of the clamp box are read)
  BrickType type = BrickType::kFloat32;
  int32_t strideY = 0, strideZ = 0;  // in voxels
  BoxRay box;
  double u = 0.5, dt = 1.0;
};

// What a run reads and updates of the ray's accumulation (RayAccumulator, volume_tracer.h).
struct RunState {
  // in
  double tEntry = 0.0;       // world t of the sample parameter s = 0
  bool checkFinite = false;  // skip samples whose value is NaN or ±Inf
  bool early = false;        // dvr: stop when transmittance <= ertT
  float ertT = 0.0f;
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

// DVR's classification, the one place where a sample's value becomes opacity and colour: the
// transfer function sampled at kNodes uniform nodes over the span of its points, with the
// opacity corrected for the step at each node, α' = 1 − (1 − α)^e, and the colour
// premultiplied by it; a value is classified by linear interpolation between its two nodes
// (constant beyond the span; NaN classifies as nothing). Per sample that is a subtraction, a
// multiplication, two table reads and a lerp per channel: nothing transcendental, whatever the
// step (each level of detail has its own table).
//
// The table is the transfer function as rendered: every skipping test of dvr asks it
// (mayContribute), so a leaf or cell it calls transparent holds only samples it classifies as
// exactly zero. Against the piecewise-linear function itself the table differs only within a
// node spacing of a point where the function bends (there the lerp cuts the corner) and by the
// corrected opacity's curvature between nodes; kNodes = 1024 keeps every frame within the
// golden tolerances (tests/golden/tolerances.h) and ≥ 50 dB of the exact evaluation
// (tests/render/simd_test.cpp, TableStaysCloseToTheTransferFunction).
class DvrClassifier {
 public:
  static constexpr int kNodes = 1024;
  DvrClassifier(const TransferFunction& tf, double opacityExponent);
  // One value with the kernels' operations: out = (α', α'·r, α'·g, α'·b).
  void classifyOne(float v, float out[4]) const;
  // Whether some value in [lo, hi] can classify with non-zero opacity (false for lo > hi, an
  // empty range). Conservative by a node each side (rounding of the node position, and of an
  // interpolated value by an ulp past its voxels). The same for every opacity exponent: α' is
  // zero exactly where α is.
  bool mayContribute(float lo, float hi) const;

  struct Tables {
    float x0 = 0.0f;     // value of node 0
    float scale = 0.0f;  // nodes per value unit: position x = (v − x0)·scale
    float last = 0.0f;   // kNodes − 1, the largest position
    // Per channel (α', α'r, α'g, α'b): kNodes + 1 entries, the last repeating node kNodes − 1
    // (a position clamped to `last` reads its pair without a bound test).
    std::vector<float> c[4];
    // The same as pairs (node i, node i + 1) at 2i, 2i + 1: one 64-bit read per lookup. 8-byte
    // aligned (vector storage).
    std::vector<float> pairs[4];
  };
  const Tables& tables() const { return t_; }

 private:
  Tables t_;
  std::vector<int32_t> nonzeroBefore_;  // per node index i: nodes below i with α > 0
};

// Rays streamed through SIMD lanes (lanes are rays): each lane holds one ray's run of samples
// in one brick, in its own brick view (every lane's fields always describe a valid run: a lane
// without a ray keeps its last one's, with k = kEnd); the kernel steps every lane that has samples left, in
// lockstep, and returns as soon as `refill` lanes or more have none (their run ended, or their
// ray terminated), so the caller gives those lanes their next run — the next stretch of the
// same ray, or a new ray. A lane's samples get exactly the operations dvrRun gives them.
// Targets narrower than kPacketLanes floats take the lanes in groups.
constexpr int kPacketLanes = 16;
struct StreamLanes {
  BrickType type = BrickType::kFloat32;
  double dt = 1.0;
  bool checkFinite = false, early = false;
  float ertT = 0.0f;  // as RunState's
  // Per lane: the address of the region's first cell in its view (strides in elements; only
  // cells of the clamp box are read), the ray in the region (BoxRay's fields), its samples
  // [k, kEnd); u and tEntry give the depth.
  int64_t addr[kPacketLanes] = {};
  int32_t strideY[kPacketLanes] = {}, strideZ[kPacketLanes] = {};
  float pA[3][kPacketLanes] = {}, dF[3][kPacketLanes] = {};
  int32_t kA[kPacketLanes] = {}, lo[3][kPacketLanes] = {}, hi[3][kPacketLanes] = {};
  double u[kPacketLanes] = {}, tEntry[kPacketLanes] = {};
  int32_t k[kPacketLanes] = {}, kEnd[kPacketLanes] = {};  // k == kEnd: nothing left in this run
  // Per lane, in and out: the ray's accumulation (RunState's dvr fields).
  float color[3][kPacketLanes] = {}, transmittance[kPacketLanes] = {};
  double depth[kPacketLanes] = {};
  uint32_t done = 0;  // lanes whose ray reached early termination
  // mip/minip (extremumStream), per lane, in and out: the running extremum, the index of the
  // nearest sample that attains it, whether any sample was taken.
  bool isMax = true;
  // xray (xrayStream), per lane, in and out: ∫μ so far; and μ's parameters.
  double optical[kPacketLanes] = {};
  double muScale = 0.0, valueOffset = 0.0;
  float extremum[kPacketLanes] = {};
  int32_t kExtremum[kPacketLanes] = {};
  uint32_t any = 0;
  int64_t taken = 0;
  int64_t laneSteps = 0;  // lanes stepped (live or idle): taken / laneSteps is the lanes' occupancy
};

// Steps the lanes as above (refill in 1..kPacketLanes). Reads up to kBrickReadSlack bytes past
// a cell's last corner; idle lanes read a live lane's first cell.
void dvrStream(StreamLanes& lanes, const DvrClassifier& tf, int refill);
// The same for mip/minip: each lane keeps its ray's extremum, and among equal values the nearest
// sample (ExtremumRun's rule, with sample indices for the depths).
void extremumStream(StreamLanes& lanes, int refill);
// The same for xray: each lane adds μ·Δt of its samples with μ > 0 (XrayRun's operations, in
// double), and records the depth of the first.
void xrayStream(StreamLanes& lanes, int refill);

// The samples k .. kEnd−1 of a run, accumulated into st front to back (dvr stops at early
// termination). Reads up to kBrickReadSlack bytes past a cell's last corner (brick_source.h).
void dvrRun(const SampleRun& run, const DvrClassifier& tf, int64_t k, int64_t kEnd, RunState& st);
void extremumRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st);  // mip / minip
void xrayRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st);

}  // namespace brickray::render
