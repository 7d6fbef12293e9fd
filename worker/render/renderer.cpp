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

namespace brickray::render {

namespace {
constexpr double kInf = std::numeric_limits<double>::infinity();
}  // namespace

// Per-ray traversal state, on the stack of the calling thread.
struct IsoTracer::RayState {
  Vec3d o;       // index-space origin, moved to where the ray enters the volume box
  Vec3d d;       // index-space direction (index units per world unit of t)
  Vec3d invd;    // 1/d on moving axes
  bool moves[3];
  int step[3];
  double tEnd;   // exit of the volume box, in the shifted parameter
  const MinMaxGrid* grid = nullptr;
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

// Amanatides–Woo DDA over a grid of cubes of `size` cells, limited to node indices [lo, hi),
// between t0 and t1. The crossing parameters are computed from the cell index directly (not
// accumulated), so a cell's [t_in, t_out] is the same whichever level the walk came from.
template <class State, class Visit>
inline bool dda(const State& rs, int64_t size, const Vec3l& lo, const Vec3l& hi, double t0, double t1,
                Visit&& visit) {
  const double invSize = 1.0 / double(size);
  const Vec3d p = rs.o + rs.d * t0;
  Vec3l idx;
  for (int a = 0; a < 3; ++a) {
    double f = std::floor(p[a] * invSize);
    f = std::min(std::max(f, double(lo[a])), double(hi[a] - 1));
    idx[a] = int64_t(f);
  }
  double t = t0;
  for (;;) {
    double tn[3];
    for (int a = 0; a < 3; ++a)
      tn[a] = rs.moves[a] ? (double((idx[a] + (rs.step[a] > 0 ? 1 : 0)) * size) - rs.o[a]) * rs.invd[a] : kInf;
    const int a = tn[0] <= tn[1] ? (tn[0] <= tn[2] ? 0 : 2) : (tn[1] <= tn[2] ? 1 : 2);
    const double tc = std::min(tn[a], t1);
    if (tc > t && visit(idx, t, tc)) return true;
    if (tn[a] >= t1) return false;
    idx[a] += rs.step[a];
    if (idx[a] < lo[a] || idx[a] >= hi[a]) return false;
    t = std::max(t, tn[a]);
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
  tr.source_ = &source;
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

IsoHit IsoTracer::trace(const Ray& ray, RenderStats& stats) const {
  IsoHit out;
  ++stats.raysCast;
  if (cellDims_.x == 0 || cellDims_.y == 0 || cellDims_.z == 0) return out;

  // Ray in index space; t stays the world parameter.
  const Vec3d o = worldToIndex_ * (ray.org - origin_);
  const Vec3d d = worldToIndex_ * ray.dir;
  RayState rs;
  rs.stats = &stats;
  double t0 = 0.0, t1 = kInf;
  for (int a = 0; a < 3; ++a) {
    const double inv = 1.0 / d[a];
    // Zero and denormal components (1/d overflows) move the ray by less than a cell over any
    // reachable distance: the ray is treated as parallel to that axis.
    rs.moves[a] = std::isfinite(inv) && d[a] != 0.0;
    rs.step[a] = d[a] > 0.0 ? 1 : -1;
    rs.invd[a] = rs.moves[a] ? inv : 0.0;
    if (!rs.moves[a]) {
      if (!(o[a] >= 0.0 && o[a] <= double(cellDims_[a]))) return out;
      continue;
    }
    double ta = (0.0 - o[a]) * inv, tb = (double(cellDims_[a]) - o[a]) * inv;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  if (!(t0 < t1) || !std::isfinite(t1)) return out;
  ++stats.raysEnteringVolume;
  rs.o = o + d * t0;
  rs.d = d;
  rs.tEnd = t1 - t0;

  bool hit;
  if (options_.useHierarchy) {
    rs.grid = &source_->grid(timestep_);
    const int top = rs.grid->levelCount() - 1;
    ++stats.nodesVisited;
    if (!rs.grid->mayContainAny(top, {0, 0, 0}, iso_, isoCount_)) {
      ++stats.nodesSkipped;
      return out;
    }
    hit = walkLevel(rs, top, {0, 0, 0}, 0.0, rs.tEnd);
  } else {
    hit = walkCells(rs, {0, 0, 0}, cellDims_, 0.0, rs.tEnd);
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

bool IsoTracer::walkLevel(RayState& rs, int level, const Vec3l& node, double t0, double t1) const {
  const Vec3l lo{node.x * MinMaxGrid::kBranching, node.y * MinMaxGrid::kBranching, node.z * MinMaxGrid::kBranching};
  if (level == 0) {
    const Vec3l leafLo{node.x * MinMaxGrid::kLeafCells, node.y * MinMaxGrid::kLeafCells,
                       node.z * MinMaxGrid::kLeafCells};
    const Vec3l leafHi = vmin(leafLo + Vec3l(MinMaxGrid::kLeafCells, MinMaxGrid::kLeafCells, MinMaxGrid::kLeafCells),
                              cellDims_);
    return walkCells(rs, leafLo, leafHi, t0, t1);
  }
  const int child = level - 1;
  const Vec3l hi = vmin(lo + Vec3l(MinMaxGrid::kBranching, MinMaxGrid::kBranching, MinMaxGrid::kBranching),
                        rs.grid->levelDims(child));
  return dda(rs, rs.grid->nodeCells(child), lo, hi, t0, t1, [&](const Vec3l& n, double ta, double tb) {
    ++rs.stats->nodesVisited;
    if (!rs.grid->mayContainAny(child, n, iso_, isoCount_)) {
      ++rs.stats->nodesSkipped;
      return false;
    }
    return walkLevel(rs, child, n, ta, tb);
  });
}

bool IsoTracer::walkCells(RayState& rs, const Vec3l& lo, const Vec3l& hi, double t0, double t1) const {
  return dda(rs, 1, lo, hi, t0, t1, [&](const Vec3l& c, double ta, double tb) { return visitCell(rs, c, ta, tb); });
}

bool IsoTracer::visitCell(RayState& rs, const Vec3l& c, double t0, double t1) const {
  ++rs.stats->cellsVisited;
  const Vec3l b{c.x >> brickShift_, c.y >> brickShift_, c.z >> brickShift_};
  if (b != rs.brick) {
    rs.view = source_->brick(timestep_, b);
    rs.brick = b;
  }
  const BrickView& v = rs.view;
  const int64_t sy = v.strideY, sz = v.strideZ;
  const float* base = v.voxels + (c.x - v.firstVoxel.x) + (c.y - v.firstVoxel.y) * sy + (c.z - v.firstVoxel.z) * sz;
  CellCorners cc{{base[0], base[1], base[sy], base[sy + 1], base[sz], base[sz + 1], base[sz + sy], base[sz + sy + 1]}};

  // Corner range; a cell with a non-finite corner is never intersected (defined behaviour).
  float mn = cc.v[0], mx = cc.v[0];
  bool finite = std::isfinite(cc.v[0]);
  for (int i = 1; i < 8; ++i) {
    mn = std::min(mn, cc.v[i]);
    mx = std::max(mx, cc.v[i]);
    finite &= std::isfinite(cc.v[i]);
  }
  bool any = false;
  if (finite)
    for (int i = 0; i < isoCount_; ++i) any |= (mn <= iso_[i] && iso_[i] <= mx);
  if (!any) {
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

namespace {

// Blinn–Phong with a headlight: the light sits at the eye, so L = V = −dir and H = L.
Vec3f shade(const Vec3f& base, const Vec3d& n, const Vec3d& dir) {
  constexpr float kAmbient = 0.12f, kDiffuse = 0.78f, kSpecular = 0.25f, kShininess = 32.0f;
  const float ndl = float(std::max(0.0, -dot(n, dir)));
  const float spec = kSpecular * std::pow(ndl, kShininess);
  return base * (kAmbient + kDiffuse * ndl) + Vec3f(spec, spec, spec);
}

}  // namespace

Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options) {
  if (scene.mode != "iso") return unimplemented("render.mode '" + scene.mode + "' is not supported (supported: iso)");
  if (options.tileSize < 1) return invalidArgument("tile size must be at least 1");
  auto camera = Camera::create(scene.camera, scene.width, scene.height);
  if (!camera) return camera.error();
  std::vector<double> isoValues;
  std::vector<Vec3f> colors;
  for (const auto& s : scene.iso) {
    isoValues.push_back(s.value);
    colors.push_back(s.color);
  }
  TracerOptions topt;
  topt.method = scene.isoMethod;
  topt.useHierarchy = options.useHierarchy;
  topt.computeNormals = scene.shading;
  auto tracer = IsoTracer::create(source, scene.timestep, isoValues, topt);
  if (!tracer) return tracer.error();

  FrameResult result;
  result.image = Image(scene.width, scene.height);
  Image& img = result.image;
  const int ts = options.tileSize;
  const int tilesX = (scene.width + ts - 1) / ts, tilesY = (scene.height + ts - 1) / ts;
  tbb::combinable<RenderStats> stats;
  const auto start = std::chrono::steady_clock::now();
  const bool shading = scene.shading;
  tbb::parallel_for(tbb::blocked_range<int>(0, tilesX * tilesY, 1), [&](const tbb::blocked_range<int>& r) {
    RenderStats& st = stats.local();
    for (int tile = r.begin(); tile < r.end(); ++tile) {
      const int x0 = (tile % tilesX) * ts, y0 = (tile / tilesX) * ts;
      const int x1 = std::min(x0 + ts, scene.width), y1 = std::min(y0 + ts, scene.height);
      for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
          const Ray ray = camera->generateRay(x, y);
          const IsoHit h = tracer->trace(ray, st);
          float* px = img.pixel(x, y);
          if (h.hit) {
            const Vec3f& base = colors[size_t(h.surface)];
            const Vec3f c = shading ? shade(base, h.normal, ray.dir) : base;
            px[0] = c.x;
            px[1] = c.y;
            px[2] = c.z;
            px[3] = 1.0f;
            img.depthAt(x, y) = float(h.t);
          } else {
            for (int i = 0; i < 4; ++i) px[i] = scene.background[i];
          }
        }
    }
  });
  result.renderSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  stats.combine_each([&](const RenderStats& s) { result.stats += s; });
  return result;
}

}  // namespace brickray::render
