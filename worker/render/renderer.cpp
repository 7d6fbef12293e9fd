#include "worker/render/renderer.h"

#include <tbb/blocked_range.h>
#include <tbb/combinable.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>

#include "worker/render/iso_intersect.h"
#include "worker/render/walk_common.h"

namespace brickray::render {

// Per-ray traversal state, on the stack of the calling thread.
struct IsoTracer::RayState {
  Vec3d o;       // index-space origin, moved to where the ray enters the volume box
  Vec3d d;       // index-space direction (index units per world unit of t)
  Vec3d invd;    // 1/d on moving axes
  bool moves[3];
  int step[3];
  double tEnd;   // exit of the volume box, in the shifted parameter
  double tBegin = 0.0;  // where the walk starts, in the shifted parameter (a hit lies beyond)
  const MinMaxGrid* grid = nullptr;
  const std::vector<std::vector<uint8_t>>* active = nullptr;
  const uint8_t* leafDistance = nullptr;
  const IsoTraversalData* nodes = nullptr;
  Vec3l brick{-1, -1, -1};
  BrickView view;
  RenderStats* stats;
  // result
  double tHit = 0.0;
  int surface = -1;
  CellCorners corners;
  Vec3f local;
};

namespace {

// Amanatides–Woo DDA over the nodes [lo, hi) of one grid level between t0 and t1. Node i
// spans cells [bound(a, i), bound(a, i+1)) along axis a; `size` is the regular node width
// (the last node along an axis may be wider). Crossing parameters are computed from the
// boundary's cell coordinate directly (not accumulated), so a cell's [t_in, t_out] is the
// same whichever level the walk came from: the hierarchical and the brute-force walk agree.
template <class State, class Bound, class Visit>
inline bool dda(const State& rs, int64_t size, const Vec3l& lo, const Vec3l& hi, double t0, double t1,
                Bound&& bound, Visit&& visit) {
  const double invSize = 1.0 / double(size);
  const Vec3d p = rs.o + rs.d * t0;
  Vec3l idx;
  for (int a = 0; a < 3; ++a) idx[a] = startNode(rs, a, p[a], invSize, t0, lo[a], hi[a], bound);
  // Next crossing per axis; only the axis just stepped changes, so only it is recomputed
  // (the same expression from the same index: still path independent).
  auto crossing = [&](int a) {
    return rs.moves[a] ? (double(bound(a, idx[a] + (rs.step[a] > 0 ? 1 : 0))) - rs.o[a]) * rs.invd[a] : kInf;
  };
  double tn[3] = {crossing(0), crossing(1), crossing(2)};
  double t = t0;
  for (;;) {
    const int a = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double tc = std::min(tn[a], t1);
    if (tc > t && visit(idx, t, tc)) return true;
    if (tn[a] >= t1) return false;
    idx[a] += rs.step[a];
    if (idx[a] < lo[a] || idx[a] >= hi[a]) return false;
    t = std::max(t, tn[a]);
    tn[a] = crossing(a);
  }
}

}  // namespace

Result<IsoTracer> IsoTracer::create(BrickSource& source, int64_t timestep, const std::vector<double>& isoValues,
                                    const TracerOptions& options) {
  const VolumeInfo& info = source.info();
  if (timestep < 0 || timestep >= info.timesteps)
    return invalidArgument("volume.timestep " + std::to_string(timestep) + " is out of range: the volume has " +
                           std::to_string(info.timesteps) + " time step(s)");
  if (isoValues.empty()) return invalidArgument("render.iso.values must not be empty");
  if (int(isoValues.size()) > kMaxSurfaces)
    return invalidArgument("render.iso.values holds " + std::to_string(isoValues.size()) +
                           " values; at most " + std::to_string(kMaxSurfaces) + " are supported");
  const int64_t b = source.brickCells();
  if (b < MinMaxGrid::kLeafCells || (b & (b - 1)) != 0)
    return internalError("brick size must be a power of two of at least 8 cells");
  if (info.axes.determinant() == 0.0) return invalidArgument("volume axes are degenerate");

  IsoTracer tr;
  std::vector<float> isoF(isoValues.begin(), isoValues.end());
  tr.active_ = options.cache ? options.cache->get(&source, timestep, isoF) : std::make_shared<IsoTraversalData>();
  tr.source_ = &source;
  tr.brickType_ = source.brickType();
  tr.timestep_ = timestep;
  tr.isoCount_ = int(isoValues.size());
  for (int i = 0; i < tr.isoCount_; ++i) {
    if (!std::isfinite(isoValues[size_t(i)]))
      return invalidArgument("render.iso.values[" + std::to_string(i) + "] is not finite");
    tr.iso_[i] = float(isoValues[size_t(i)]);
  }
  tr.options_ = options;
  tr.origin_ = info.origin;
  tr.worldToIndex_ = info.axes.inverse();
  tr.normalMatrix_ = tr.worldToIndex_.transposed();
  tr.cellDims_ = {std::max<int64_t>(info.dims.x - 1, 0), std::max<int64_t>(info.dims.y - 1, 0),
                  std::max<int64_t>(info.dims.z - 1, 0)};
  tr.brickCells_ = b;
  tr.brickShift_ = 0;
  while ((int64_t(1) << tr.brickShift_) < b) ++tr.brickShift_;
  const Vec3d sp = info.spacing();
  tr.minCellT_ = std::min({sp.x, sp.y, sp.z});
  return tr;
}

std::shared_ptr<IsoTraversalData> TraversalCache::get(const BrickSource* source, int64_t timestep,
                                                       const std::vector<float>& iso) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!data_ || source != source_ || source->info().dims != dims_ || timestep != timestep_ || iso != iso_) {
    data_ = std::make_shared<IsoTraversalData>();
    source_ = source;
    dims_ = source->info().dims;
    timestep_ = timestep;
    iso_ = iso;
  }
  return data_;
}

const IsoTraversalData& IsoTracer::activeNodes(const MinMaxGrid& g) const {
  std::call_once(active_->once, [&] {
    active_->levels.resize(size_t(g.levelCount()));
    for (int l = 0; l < g.levelCount(); ++l) {
      const Vec3l& d = g.levelDims(l);
      auto& flags = active_->levels[size_t(l)];
      flags.resize(size_t(d.x * d.y * d.z));
      for (int64_t z = 0; z < d.z; ++z)
        for (int64_t y = 0; y < d.y; ++y)
          for (int64_t x = 0; x < d.x; ++x)
            flags[size_t(x + d.x * (y + d.y * z))] = g.mayContainAny(l, {x, y, z}, iso_, isoCount_) ? 1 : 0;
    }
    if (g.levelCount() == 0) return;
    active_->leafDistance = chessboardDistance(active_->levels[0], g.levelDims(0));
    // Aligned 8³ cell blocks; the remainder cells of the last leaf form extra blocks.
    const Vec3l& cd = g.cellDims();
    const Vec3l& ld = g.levelDims(0);
    const Vec3l bd{(cd.x + 7) / 8, (cd.y + 7) / 8, (cd.z + 7) / 8};
    active_->blockDims = bd;
    active_->blockSlot.assign(size_t(bd.x * bd.y * bd.z), -1);
    int32_t slots = 0;
    for (int64_t z = 0; z < bd.z; ++z)
      for (int64_t y = 0; y < bd.y; ++y)
        for (int64_t x = 0; x < bd.x; ++x) {
          const Vec3l leaf{std::min(x, ld.x - 1), std::min(y, ld.y - 1), std::min(z, ld.z - 1)};
          if (active_->levels[0][size_t(leaf.x + ld.x * (leaf.y + ld.y * leaf.z))])
            active_->blockSlot[size_t(x + bd.x * (y + bd.y * z))] = slots++;
        }
    active_->blockReady.reset(new std::atomic<uint8_t>[size_t(slots)]);
    active_->blockBits.reset(new std::atomic<uint64_t>[size_t(slots) * 8]);
    active_->blockBox.reset(new std::atomic<uint32_t>[size_t(slots)]);
    for (int32_t i = 0; i < slots; ++i) active_->blockReady[size_t(i)].store(0, std::memory_order_relaxed);
  });
  return *active_;
}

IsoHit IsoTracer::trace(const Ray& ray, RenderStats& stats, double tMin) const {
  IsoHit out;
  ++stats.raysCast;
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return out;
  if (!options_.useHierarchy) tMin = 0.0;  // the reference walk takes no hint
  if (tMin == kInf) {
    ++stats.raysCulled;
    return out;
  }

  // Ray in index space; t stays the world parameter.
  const Vec3d o = worldToIndex_ * (ray.org - origin_);
  const Vec3d d = worldToIndex_ * ray.dir;
  RayState rs;
  rs.stats = &stats;
  double t0, t1;
  if (!clipToIndexBox(o, d, cellDims_, 0.0, rs, t0, t1)) return out;
  ++stats.raysEnteringVolume;
  // The origin moves to the box entry whatever tMin is, so every crossing parameter (and so
  // every cell segment) is the one the walk from the entry would compute.
  rs.o = o + d * t0;
  rs.d = d;
  rs.tEnd = t1 - t0;
  rs.tBegin = std::max(0.0, tMin - t0);
  if (!(rs.tBegin < rs.tEnd)) return out;

  bool hit = false;
  switch (brickType_) {
    case BrickType::kUInt8: hit = walk<uint8_t>(rs); break;
    case BrickType::kUInt16: hit = walk<uint16_t>(rs); break;
    case BrickType::kInt16: hit = walk<int16_t>(rs); break;
    case BrickType::kFloat32: hit = walk<float>(rs); break;
  }
  if (!hit) return out;

  ++stats.raysHit;
  out.hit = true;
  out.t = t0 + rs.tHit;
  out.surface = rs.surface;
  if (options_.computeNormals) {
    const Vec3f p{std::clamp(rs.local.x, 0.0f, 1.0f), std::clamp(rs.local.y, 0.0f, 1.0f),
                  std::clamp(rs.local.z, 0.0f, 1.0f)};
    const Vec3f g = cellGradient(rs.corners, p);
    Vec3d n = normalMatrix_ * Vec3d(g);
    const double len = length(n);
    n = (len > 0.0 && std::isfinite(len)) ? n / len : -ray.dir;
    if (dot(n, ray.dir) > 0.0) n = -n;  // two-sided: face the viewer
    out.normal = n;
  }
  return out;
}

namespace {

// Pixel-space projection of world points for the camera conventions of DESIGN.md.
struct Projector {
  const Camera& cam;
  bool perspective;
  Vec3d eye, f, r, u;
  double sx, sy;  // world-to-NDC scale: 1/(halfH·aspect), 1/halfH

  explicit Projector(const Camera& c)
      : cam(c), perspective(c.desc().type == CameraDesc::Type::kPerspective), eye(c.desc().eye), f(c.forward()),
        r(c.right()), u(c.upVector()), sx(1.0 / (c.halfHeight() * c.aspect())), sy(1.0 / c.halfHeight()) {}

  // Projects the 8 corners of a world-space parallelepiped. Returns false when the ray
  // parameter of any point of it is negative for every ray (behind the eye or image plane).
  // full = true when the box straddles the eye plane (every pixel may see it). Otherwise
  // [x0, x1] x [y0, y1] bounds the pixel centres whose rays may meet it, and tLow bounds the
  // ray parameter of any of its points from below.
  bool project(const Vec3d corners[8], double& x0, double& x1, double& y0, double& y1, double& tLow,
               bool& full) const {
    double zmin = kInf, zmax = -kInf;
    x0 = y0 = kInf;
    x1 = y1 = -kInf;
    double zs[8];
    for (int i = 0; i < 8; ++i) {
      zs[i] = dot(corners[i] - eye, f);
      zmin = std::min(zmin, zs[i]);
      zmax = std::max(zmax, zs[i]);
    }
    if (zmax < 0.0) return false;
    full = perspective && zmin <= 0.0;
    // t ≥ dot(p − eye, f) for a perspective ray through p (|p − eye| ≥ its projection on f),
    // t = dot(p − eye, f) for an orthographic one.
    tLow = std::max(0.0, zmin);
    if (full) return true;
    for (int i = 0; i < 8; ++i) {
      const Vec3d v = corners[i] - eye;
      const double w = perspective ? 1.0 / zs[i] : 1.0;
      const double nx = dot(v, r) * w * sx, ny = dot(v, u) * w * sy;
      // Pixel-centre coordinates: px = (nx + 1)·W/2 − 0.5, py = (1 − ny)·H/2 − 0.5.
      const double px = (nx + 1.0) * 0.5 * cam.width() - 0.5, py = (1.0 - ny) * 0.5 * cam.height() - 0.5;
      x0 = std::min(x0, px);
      x1 = std::max(x1, px);
      y0 = std::min(y0, py);
      y1 = std::max(y1, py);
    }
    return true;
  }
};

}  // namespace

bool IsoTracer::volumeInView(const Camera& camera) const {
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return false;
  const VolumeInfo& info = source_->info();
  Vec3d corners[8];
  info.indexBoxCorners({0, 0, 0}, Vec3d(cellDims_), corners);
  double x0, x1, y0, y1, tLow;
  bool full;
  if (!Projector(camera).project(corners, x0, x1, y0, y1, tLow, full)) return false;
  return full || (x1 >= -1.0 && x0 <= camera.width() && y1 >= -1.0 && y0 <= camera.height());
}

std::vector<float> IsoTracer::startBounds(const Camera& camera) const {
  const MinMaxGrid& g = source_->grid(timestep_);
  if (g.levelCount() == 0)
    return std::vector<float>(size_t(camera.width()) * size_t(camera.height()), std::numeric_limits<float>::infinity());
  return leafStartBounds(camera, source_->info(), g, activeNodes(g).levels[0]);
}

std::vector<float> leafStartBounds(const Camera& camera, const VolumeInfo& info, const MinMaxGrid& g,
                                   const std::vector<uint8_t>& active) {
  const int W = camera.width(), H = camera.height();
  std::vector<float> bounds(size_t(W) * size_t(H), std::numeric_limits<float>::infinity());
  if (g.levelCount() == 0) return bounds;
  const Projector proj(camera);
  // Rasterised in blocks of 4x4 pixels (a block is covered when any of its pixels may be),
  // so a close-up view where every leaf covers many pixels stays cheap.
  constexpr int kB = 4;
  const int bw = (W + kB - 1) / kB, bh = (H + kB - 1) / kB;
  std::vector<float> blocks(size_t(bw) * size_t(bh), std::numeric_limits<float>::infinity());
  const Vec3l& ld = g.levelDims(0);
  const Vec3d sp = info.spacing();
  const double margin = 1e-6 * std::max({sp.x, sp.y, sp.z});
  for (int64_t z = 0; z < ld.z; ++z)
    for (int64_t y = 0; y < ld.y; ++y)
      for (int64_t x = 0; x < ld.x; ++x) {
        if (!active[size_t(x + ld.x * (y + ld.y * z))]) continue;
        Vec3d corners[8];
        info.indexBoxCorners(Vec3d(g.nodeFirstCell(0, {x, y, z})), Vec3d(g.nodeEndCell(0, {x, y, z})), corners);
        double x0, x1, y0, y1, tLow;
        bool full;
        if (!proj.project(corners, x0, x1, y0, y1, tLow, full)) continue;
        // Strictly before the box: the walk then enters the box's leaf at its own crossing.
        const float t = float(std::max(0.0, tLow * (1.0 - 1e-6) - margin));
        int bx0 = 0, bx1 = bw - 1, by0 = 0, by1 = bh - 1;
        if (!full) {
          // One pixel of slack around the projected corners, then to blocks.
          const double px0 = std::floor(x0) - 1, px1 = std::ceil(x1) + 1;
          const double py0 = std::floor(y0) - 1, py1 = std::ceil(y1) + 1;
          if (px1 < 0 || py1 < 0 || px0 > W - 1 || py0 > H - 1) continue;
          bx0 = int(std::max(0.0, px0)) / kB;
          bx1 = int(std::min(double(W - 1), px1)) / kB;
          by0 = int(std::max(0.0, py0)) / kB;
          by1 = int(std::min(double(H - 1), py1)) / kB;
        }
        for (int by = by0; by <= by1; ++by)
          for (int bx = bx0; bx <= bx1; ++bx) {
            float& b = blocks[size_t(by) * size_t(bw) + size_t(bx)];
            b = std::min(b, t);
          }
      }
  for (int py = 0; py < H; ++py)
    for (int px = 0; px < W; ++px) bounds[size_t(py) * size_t(W) + size_t(px)] = blocks[size_t(py / kB) * size_t(bw) + size_t(px / kB)];
  return bounds;
}

template <class T>
bool IsoTracer::walk(RayState& rs) const {
  if (!options_.useHierarchy) return walkCells<T>(rs, {0, 0, 0}, cellDims_, 0.0, rs.tEnd);
  rs.grid = &source_->grid(timestep_);
  const IsoTraversalData& an = activeNodes(*rs.grid);
  rs.active = &an.levels;
  rs.leafDistance = an.leafDistance.data();
  rs.nodes = &an;
  const int top = rs.grid->levelCount() - 1;
  ++rs.stats->nodesVisited;
  if (!(*rs.active)[size_t(top)][0]) {
    ++rs.stats->nodesSkipped;
    return false;
  }
  return walkLevel<T>(rs, top, {0, 0, 0}, rs.tBegin, rs.tEnd);
}

template <class T>
bool IsoTracer::walkLevel(RayState& rs, int level, const Vec3l& node, double t0, double t1) const {
  const MinMaxGrid& g = *rs.grid;
  if (level == 0) return walkCells<T>(rs, g.nodeFirstCell(0, node), g.nodeEndCell(0, node), t0, t1);
  const int child = level - 1;
  constexpr int64_t kB = MinMaxGrid::kBranching;
  const Vec3l lo{node.x * kB, node.y * kB, node.z * kB};
  const Vec3l& cd = g.levelDims(child);
  const Vec3l hi = vmin(lo + Vec3l(kB, kB, kB), cd);
  if (child == 0) return walkLeaves<T>(rs, lo, hi, t0, t1);
  const uint8_t* active = (*rs.active)[size_t(child)].data();
  return dda(
      rs, g.nodeCells(child), lo, hi, t0, t1, [&](int a, int64_t i) { return g.nodeBoundary(child, a, i); },
      [&](const Vec3l& n, double ta, double tb) {
        ++rs.stats->nodesVisited;
        if (!active[n.x + cd.x * (n.y + cd.y * n.z)]) {
          ++rs.stats->nodesSkipped;
          return false;
        }
        return walkLevel<T>(rs, child, n, ta, tb);
      });
}

// The leaf-level DDA of walkLevel, plus proximity leaps: crossing parameters and the cells
// handed to walkCells are exactly those of the plain DDA; a leap only skips inactive leaves.
template <class T>
bool IsoTracer::walkLeaves(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const {
  const MinMaxGrid& g = *rs.grid;
  const Vec3l& ld = g.levelDims(0);
  const double invSize = 1.0 / double(MinMaxGrid::kLeafCells);
  auto leafBound = [&](int a, int64_t i) { return g.nodeBoundary(0, a, i); };
  auto startIndex = [&](int a, double pa, double t) { return startNode(rs, a, pa, invSize, t, lo[a], hi[a], leafBound); };
  auto planeT = [&](int a, int64_t leafBoundary) {
    return (double(g.nodeBoundary(0, a, leafBoundary)) - rs.o[a]) * rs.invd[a];
  };
  Vec3l idx;
  {
    const Vec3d p = rs.o + rs.d * t0;
    for (int a = 0; a < 3; ++a) idx[a] = startIndex(a, p[a], t0);
  }
  auto crossing = [&](int a) { return rs.moves[a] ? planeT(a, idx[a] + (rs.step[a] > 0 ? 1 : 0)) : kInf; };
  double tn[3] = {crossing(0), crossing(1), crossing(2)};
  double t = t0;
  for (;;) {
    ++rs.stats->nodesVisited;
    const int k = rs.leafDistance[idx.x + ld.x * (idx.y + ld.y * idx.z)];
    if (k >= 2) {
      // Leap to where the ray leaves the inactive cube [idx − (k−1), idx + (k−1)], clipped to
      // this node's leaves.
      ++rs.stats->nodesSkipped;
      if (!proximityLeap(rs, k, lo, hi, t1, idx, t, planeT, startIndex)) return false;
      for (int a = 0; a < 3; ++a) tn[a] = crossing(a);
      continue;
    }
    const int a = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double tc = std::min(tn[a], t1);
    if (k == 0) {
      if (tc > t && visitActiveLeaf<T>(rs, idx, t, tc)) return true;
    } else {
      ++rs.stats->nodesSkipped;
    }
    if (tn[a] >= t1) return false;
    idx[a] += rs.step[a];
    if (idx[a] < lo[a] || idx[a] >= hi[a]) return false;
    t = std::max(t, tn[a]);
    tn[a] = crossing(a);
  }
}

// An active leaf: the cells the ray crosses in [t0, t1]. A leaf that is one 8³ block (all but
// the last along an axis) first clips the segment to the box of the block's set cells, with
// the crossing expressions of the DDA, so the cells walked keep their exact [t_in, t_out].
template <class T>
bool IsoTracer::visitActiveLeaf(RayState& rs, const Vec3l& leaf, double t0, double t1) const {
  const MinMaxGrid& g = *rs.grid;
  const Vec3l cLo = g.nodeFirstCell(0, leaf), cHi = g.nodeEndCell(0, leaf);
  if (cHi.x - cLo.x > 8 || cHi.y - cLo.y > 8 || cHi.z - cLo.z > 8) return walkCells<T>(rs, cLo, cHi, t0, t1);

  const IsoTraversalData& an = *rs.nodes;
  const int32_t slot = readyBlockSlot<T>(rs, leaf);  // a leaf of 8³ cells is block `leaf`
  const uint32_t box = an.blockBox[size_t(slot)].load(std::memory_order_relaxed);
  if (box == 0) return false;
  Vec3l lo, hi;
  double ta = t0, tb = t1;
  if (!clipToCellBox(rs, box, cLo, cHi, lo, hi, ta, tb)) return false;
  return walkCells<T>(rs, lo, hi, ta, tb);
}

// The cell-level DDA: the generic dda() written out with scalar crossings (it runs for
// every cell a ray touches). Same crossing expressions, so the same [t_in, t_out] per cell.
// Inside the hierarchy the block bits reject a cell before any voxel is loaded.
template <class T>
bool IsoTracer::walkCells(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const {
  const Vec3d p = rs.o + rs.d * t0;
  auto start = [&](int a) { return startNode(rs, a, p[a], 1.0, t0, lo[a], hi[a], [](int, int64_t i) { return i; }); };
  int64_t ix = start(0), iy = start(1), iz = start(2);
  const int64_t sx = rs.step[0], sy = rs.step[1], sz = rs.step[2];
  const int64_t ox = sx > 0 ? 1 : 0, oy = sy > 0 ? 1 : 0, oz = sz > 0 ? 1 : 0;
  const double ox0 = rs.o.x, oy0 = rs.o.y, oz0 = rs.o.z;
  const double ivx = rs.invd.x, ivy = rs.invd.y, ivz = rs.invd.z;
  const bool mx = rs.moves[0], my = rs.moves[1], mz = rs.moves[2];
  double tx = mx ? (double(ix + ox) - ox0) * ivx : kInf;
  double ty = my ? (double(iy + oy) - oy0) * ivy : kInf;
  double tz = mz ? (double(iz + oz) - oz0) * ivz : kInf;

  // Block bits of the current 8³ block (a leaf is one block except the last along an axis).
  const IsoTraversalData* an = rs.nodes;
  int64_t blockKey = -1;
  const std::atomic<uint64_t>* bits = nullptr;
  double t = t0;
  for (;;) {
    const double tc = std::min(std::min(tx, ty), std::min(tz, t1));
    if (tc > t) {
      bool candidate = true;
      if (an) {
        const int64_t bx = ix >> 3, by = iy >> 3, bz = iz >> 3;
        const int64_t key = bx + an->blockDims.x * (by + an->blockDims.y * bz);
        if (key != blockKey) {
          blockKey = key;
          bits = &an->blockBits[size_t(readyBlockSlot<T>(rs, {bx, by, bz})) * 8];
        }
        const int bit = int((ix & 7) + 8 * ((iy & 7) + 8 * (iz & 7)));
        ++rs.stats->cellsVisited;
        candidate = (bits[bit >> 6].load(std::memory_order_relaxed) >> (bit & 63)) & 1;
        if (!candidate) ++rs.stats->cellsSkipped;
      }
      if (candidate && visitCell<T>(rs, {ix, iy, iz}, t, tc, an != nullptr)) return true;
    }
    // Step along the axis of the nearest crossing (ties: x, then y, then z).
    if (tx <= ty && tx <= tz) {
      if (tx >= t1) return false;
      ix += sx;
      if (ix < lo.x || ix >= hi.x) return false;
      t = std::max(t, tx);
      tx = (double(ix + ox) - ox0) * ivx;
    } else if (ty <= tz) {
      if (ty >= t1) return false;
      iy += sy;
      if (iy < lo.y || iy >= hi.y) return false;
      t = std::max(t, ty);
      ty = (double(iy + oy) - oy0) * ivy;
    } else {
      if (tz >= t1) return false;
      iz += sz;
      if (iz < lo.z || iz >= hi.z) return false;
      t = std::max(t, tz);
      tz = (double(iz + oz) - oz0) * ivz;
    }
  }
}

bool IsoTracer::cornersMayHit(const CellCorners& cc, bool checkFinite, float& mn, float& mx) const {
  mn = cc.v[0];
  mx = cc.v[0];
  for (int i = 1; i < 8; ++i) {
    mn = std::min(mn, cc.v[i]);
    mx = std::max(mx, cc.v[i]);
  }
  bool any = false;
  for (int i = 0; i < isoCount_; ++i) any |= (mn <= iso_[i] && iso_[i] <= mx);
  if (any && checkFinite)
    for (int i = 0; i < 8; ++i) any &= std::isfinite(cc.v[i]);
  return any;
}


template <class T>
int32_t IsoTracer::readyBlockSlot(RayState& rs, const Vec3l& block) const {
  const IsoTraversalData& an = *rs.nodes;
  const int32_t slot = an.blockSlot[size_t(block.x + an.blockDims.x * (block.y + an.blockDims.y * block.z))];
  if (!an.blockReady[size_t(slot)].load(std::memory_order_acquire)) computeBlockBits<T>(rs, block, slot);
  return slot;
}

template <class T>
void IsoTracer::computeBlockBits(RayState& rs, const Vec3l& block, int32_t slot) const {
  // A block lies inside one brick (bricks are multiples of 8 cells wide).
  const Vec3l lo{block.x * 8, block.y * 8, block.z * 8};
  const Vec3l hi = vmin(lo + Vec3l(8, 8, 8), cellDims_);
  const BrickView v = source_->brick(timestep_, {lo.x >> brickShift_, lo.y >> brickShift_, lo.z >> brickShift_});
  const bool checkFinite = rs.grid->hasNonFinite();
  uint64_t words[8] = {};
  uint32_t bl[3] = {8, 8, 8}, bh[3] = {0, 0, 0};
  for (int64_t z = lo.z; z < hi.z; ++z)
    for (int64_t y = lo.y; y < hi.y; ++y)
      for (int64_t x = lo.x; x < hi.x; ++x) {
        float mn, mx;
        if (cornersMayHit(loadCorners<T>(v, {x, y, z}), checkFinite, mn, mx)) {
          const uint32_t off[3] = {uint32_t(x - lo.x), uint32_t(y - lo.y), uint32_t(z - lo.z)};
          const int bit = int(off[0] + 8 * (off[1] + 8 * off[2]));
          words[bit >> 6] |= uint64_t(1) << (bit & 63);
          for (int a = 0; a < 3; ++a) {
            bl[a] = std::min(bl[a], off[a]);
            bh[a] = std::max(bh[a], off[a] + 1);
          }
        }
      }
  const uint32_t box =
      bh[0] == 0 ? 0u : (bl[0] | bl[1] << 4 | bl[2] << 8 | bh[0] << 12 | bh[1] << 16 | bh[2] << 20);
  // Racing threads compute identical words; the release store publishes them.
  auto* bits = &rs.nodes->blockBits[size_t(slot) * 8];
  for (int i = 0; i < 8; ++i) bits[i].store(words[i], std::memory_order_relaxed);
  rs.nodes->blockBox[size_t(slot)].store(box, std::memory_order_relaxed);
  rs.nodes->blockReady[size_t(slot)].store(1, std::memory_order_release);
}

template <class T>
bool IsoTracer::visitCell(RayState& rs, const Vec3l& c, double t0, double t1, bool bitSet) const {
  if (!bitSet) ++rs.stats->cellsVisited;  // else walkCells counted it with its bit test
  const Vec3l b{c.x >> brickShift_, c.y >> brickShift_, c.z >> brickShift_};
  if (b != rs.brick) {
    rs.view = source_->brick(timestep_, b);
    rs.brick = b;
  }
  const CellCorners cc = loadCorners<T>(rs.view, c);

  // Corner range; a cell with a non-finite corner is never intersected (defined behaviour).
  // The finiteness test is skipped when the grid knows the volume holds no such value.
  // With a single iso-value a set block bit already is this test's answer.
  float mn = -std::numeric_limits<float>::infinity(), mx = std::numeric_limits<float>::infinity();
  if (!(bitSet && isoCount_ == 1) && !cornersMayHit(cc, !rs.grid || rs.grid->hasNonFinite(), mn, mx)) {
    ++rs.stats->cellsSkipped;
    return false;
  }
  ++rs.stats->cellsIntersected;

  const Vec3d e = rs.o + rs.d * t0 - Vec3d(c);
  const double len = t1 - t0;
  double best = kInf;
  int bestSurface = -1;
  if (options_.method == IsoMethod::kCardano) {
    double base4[4];
    cellCubic<double>(cc, e, rs.d, base4);
    for (int i = 0; i < isoCount_; ++i) {
      if (!(mn <= iso_[i] && iso_[i] <= mx)) continue;
      const double coef[4] = {base4[0], base4[1], base4[2], base4[3] - double(iso_[i])};
      double s;
      if (intersectCardano(coef, len, s) && s < best) {
        best = s;
        bestSurface = i;
      }
    }
  } else {
    float base4[4];
    cellCubic<float>(cc, Vec3f(e), Vec3f(rs.d), base4);
    const float lenf = float(len);
    const float tol = float(1e-5 * minCellT_);
    for (int i = 0; i < isoCount_; ++i) {
      if (!(mn <= iso_[i] && iso_[i] <= mx)) continue;
      const float coef[4] = {base4[0], base4[1], base4[2], base4[3] - iso_[i]};
      float s;
      const bool found = options_.method == IsoMethod::kMarmitt ? intersectMarmitt(coef, lenf, tol, s)
                                                                : intersectNeubauer(coef, lenf, s);
      if (found && double(s) < best) {
        best = double(s);
        bestSurface = i;
      }
    }
  }
  if (bestSurface < 0) return false;
  rs.tHit = t0 + best;
  rs.surface = bestSurface;
  rs.corners = cc;
  rs.local = Vec3f(e + rs.d * best);
  return true;
}


}  // namespace brickray::render
