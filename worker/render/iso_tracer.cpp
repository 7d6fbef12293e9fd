#include "worker/render/iso_tracer.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <optional>
#include <string>

#include "worker/render/cell_access.h"
#include "worker/render/dda.h"
#include "worker/render/filters.h"
#include "worker/render/iso_intersect.h"
#include "worker/render/start_bounds.h"

namespace brickray::render {

namespace {

// The corner range [mn, mx] of a cell; true when it contains one of the iso-values (and, with
// checkFinite, no corner is NaN or ±Inf: such a cell is never intersected).
bool cornersMayHit(const CellCorners& cc, const float* iso, int n, bool checkFinite, float& mn, float& mx) {
  mn = cc.v[0];
  mx = cc.v[0];
  for (int i = 1; i < 8; ++i) {
    mn = std::min(mn, cc.v[i]);
    mx = std::max(mx, cc.v[i]);
  }
  bool any = false;
  for (int i = 0; i < n; ++i) any |= (mn <= iso[i] && iso[i] <= mx);
  if (any && checkFinite)
    for (int i = 0; i < 8; ++i) any &= std::isfinite(cc.v[i]);
  return any;
}

// The trilinear cell at the centre of a 4³ stencil.
CellCorners cornersOf(const Stencil4& s) {
  CellCorners c;
  for (int i = 0; i < 8; ++i) c.v[i] = s.at(1 + (i & 1), 1 + ((i >> 1) & 1), 1 + (i >> 2));
  return c;
}

}  // namespace

// Per-ray state, on the stack of the calling thread.
struct IsoTracer::Ray3 {
  IndexRay r;
  BrickCursor cursor;
  const ValueSelector* sel = nullptr;  // null: the brute-force walk
  bool checkFinite = true;
  RenderStats* stats = nullptr;
  // result
  double sHit = 0.0;
  int surface = -1;
  CellCorners corners;
  Vec3f local;
  Vec3l cell{0, 0, 0};
  bool haveStencil = false;  // stencil holds the 4³ voxels around `cell` (tricubic)
  Stencil4 stencil;
  // Single voxels, for the stencils wider than a cell (the tricubic filters, central
  // differences): made on first use (most rays never need one).
  std::optional<VoxelReader> reader;
  BrickSource* source;
  int64_t timestep;
  VoxelReader& voxels() {
    if (!reader) reader.emplace(*source, timestep);
    return *reader;
  }

  Ray3(BrickSource& s, int64_t t) : cursor(s, t), source(&s), timestep(t) {}
};

Result<IsoTracer> IsoTracer::create(BrickSource& source, int64_t timestep, const std::vector<double>& isoValues,
                                    const TracerOptions& options) {
  auto space = VolumeSpace::of(source, timestep);
  if (!space) return space.error();
  if (isoValues.empty()) return invalidArgument("render.iso.values must not be empty");
  if (int(isoValues.size()) > kMaxSurfaces)
    return invalidArgument("render.iso.values holds " + std::to_string(isoValues.size()) +
                           " values; at most " + std::to_string(kMaxSurfaces) + " are supported");
  IsoTracer tr;
  tr.lazy_ = std::make_shared<Lazy>();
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
  tr.space_ = *space;
  return tr;
}

const ValueSelector* IsoTracer::selector() const {
  if (!options_.useHierarchy) return nullptr;
  std::call_once(lazy_->once, [&] {
    // The key: the filter and the iso-values, exactly (their float bits decide every test).
    const bool cubic = isTricubic(options_.filter);
    std::string key = std::string("iso ") + filterModeName(options_.filter);
    char buf[32];
    for (int i = 0; i < isoCount_; ++i) {
      std::snprintf(buf, sizeof buf, " %a", double(iso_[i]));
      key += buf;
    }
    // The predicates own their data: a cached selector outlives this tracer.
    const std::vector<float> iso(iso_, iso_ + isoCount_);
    auto build = [&] {
      // The tricubic filters reconstruct a cell from the voxels (or coefficients) one beyond
      // it: their leaves are tested on the grid dilated by a node, and every cell of an active
      // leaf is a candidate (visitCubic culls it by its own 4³ stencil).
      std::shared_ptr<const MinMaxGrid> grid;
      if (cubic)
        grid = std::make_shared<const MinMaxGrid>(
            (options_.coefficients ? options_.coefficients->grid : source_->grid(timestep_)).dilated());
      const bool checkFinite = (grid ? *grid : source_->grid(timestep_)).hasNonFinite();
      ValueSelector::CellPredicate cell = [iso, checkFinite](const CellCorners& cc) {
        float mn, mx;
        return cornersMayHit(cc, iso.data(), int(iso.size()), checkFinite, mn, mx);
      };
      if (cubic) cell = [](const CellCorners&) { return true; };
      return ValueSelector::build(
          *source_, timestep_,
          [iso](float lo, float hi) {
            for (float v : iso)
              if (lo <= v && v <= hi) return true;
            return false;
          },
          std::move(cell), grid);
    };
    lazy_->selector = options_.cache ? options_.cache->selector(source_, timestep_, key, nullptr, build)
                                     : std::shared_ptr<const ValueSelector>(build());
  });
  return lazy_->selector.get();
}

bool IsoTracer::volumeInView(const Camera& camera) const { return render::volumeInView(camera, source_->info()); }

std::vector<float> IsoTracer::startBounds(const Camera& camera) const {
  const ValueSelector* sel = selector();
  if (!sel || sel->grid().levelCount() == 0)
    return std::vector<float>(size_t(camera.width()) * size_t(camera.height()), std::numeric_limits<float>::infinity());
  return leafStartBounds(camera, source_->info(), *sel);
}

IsoHit IsoTracer::trace(const Ray& ray, RenderStats& stats, double tMin, double tMax, bool countRay) const {
  IsoHit out;
  if (countRay) ++stats.raysCast;
  if (space_.empty()) return out;
  if (tMin == kInf) {
    if (countRay) ++stats.raysCulled;
    return out;
  }
  Ray3 rs(*source_, timestep_);
  rs.r = space_.ray(ray, BoxPolicy::kExact);
  if (!rs.r.inside) return out;
  if (countRay) ++stats.raysEnteringVolume;
  rs.stats = &stats;
  rs.sel = selector();
  rs.checkFinite = !rs.sel || rs.sel->grid().hasNonFinite();
  // The origin stays at the box entry whatever tMin is, so every cell segment is the one the
  // walk from the entry computes.
  const double s0 = std::max(0.0, tMin - rs.r.tEntry);
  const double s1 = std::min(rs.r.sEnd(), tMax - rs.r.tEntry);
  if (!(s0 < s1)) return out;
  out.entered = true;

  const bool hit = withBrickType(brickType_, [&](auto tag) {
    using T = typename decltype(tag)::type;
    return walkSegments<T>(rs, s0, s1);
  });
  if (!hit) return out;

  if (countRay) ++stats.raysHit;
  out.hit = true;
  out.t = rs.r.tEntry + rs.sHit;
  out.surface = rs.surface;
  if (options_.computeNormals) out.normal = hitNormal(rs, ray.dir);
  return out;
}

Vec3d IsoTracer::hitNormal(Ray3& rs, const Vec3d& dir) const {
  const Vec3f p{std::clamp(rs.local.x, 0.0f, 1.0f), std::clamp(rs.local.y, 0.0f, 1.0f),
                std::clamp(rs.local.z, 0.0f, 1.0f)};
  const GradientMode g = options_.gradient == GradientMode::kFilter && options_.filter == FilterMode::kTrilinear
                             ? GradientMode::kCell
                             : options_.gradient;
  if (g == GradientMode::kCell) return cellNormal(rs.corners, p, space_.normalMatrix, dir);
  // Central differences of the voxels; the filter's gradient from its own stencil (the
  // coefficients, when prefiltered).
  if (g == GradientMode::kCentral && (!rs.haveStencil || options_.coefficients)) {
    rs.voxels().stencil(rs.cell, rs.stencil);
    rs.haveStencil = true;
  }
  const Vec3d grad = g == GradientMode::kCentral ? Vec3d(centralGradient<float>(rs.stencil, p))
                                                 : bsplineGradient<double>(rs.stencil, Vec3d(rs.local));
  return normalFromGradient(grad, space_.normalMatrix, dir);
}

bool IsoTracer::visitCubic(Ray3& rs, const Vec3l& c, double s0, double s1) const {
  if (!rs.sel) ++rs.stats->cellsVisited;  // else walkCells counted it with its bit test
  Stencil4 st;
  if (options_.coefficients)
    st = gatherStencil(c, options_.coefficients->dims, *options_.coefficients, StencilBoundary::kMirror);
  else
    rs.voxels().stencil(c, st);
  // The B-spline is a convex combination of the 64 voxels: outside their range no crossing.
  float mn = st.v[0], mx = st.v[0];
  bool finite = true;
  for (float v : st.v) {
    mn = std::min(mn, v);
    mx = std::max(mx, v);
    finite = finite && std::isfinite(v);
  }
  bool any = false;
  for (int i = 0; i < isoCount_; ++i) any |= (mn <= iso_[i] && iso_[i] <= mx);
  if (!any || !finite) {
    ++rs.stats->cellsSkipped;
    return false;
  }
  ++rs.stats->cellsIntersected;
  const Vec3d e = rs.r.o + rs.r.d * s0 - Vec3d(c);
  const Vec3d& d = rs.r.d;
  const double len = s1 - s0;
  auto f = [&](double s) { return bsplineValue<double>(st, e + d * s); };
  // Sub-samples at most a quarter cell apart bracket the crossings.
  const int n = std::clamp(int(std::ceil(len * length(d) / 0.25)), 1, 16);
  const double tol = options_.tolerance * space_.minSpacing;
  double best = kInf;
  int bestSurface = -1;
  double sPrev = 0.0, fPrev = f(0.0);
  for (int k = 1; k <= n && bestSurface < 0; ++k) {
    const double sk = len * double(k) / double(n);
    const double fk = f(sk);
    for (int i = 0; i < isoCount_; ++i) {
      const double iso = double(iso_[i]);
      double a = sPrev, fa = fPrev - iso, b = sk, fb = fk - iso;
      if (!((fa <= 0.0 && fb >= 0.0) || (fa >= 0.0 && fb <= 0.0))) continue;
      double s = fa == 0.0 ? a : (fb == 0.0 ? b : a + (b - a) * fa / (fa - fb));
      // Safeguarded Newton: the derivative along the ray is the gradient's projection; a step
      // leaving the bracket falls back to bisection.
      for (int it = 0; it < 32 && fa != 0.0 && fb != 0.0; ++it) {
        const ValueGradient<double> vg = bsplineValueGradient<double>(st, e + d * s);
        const Vec3d& grad = vg.gradient;
        const double fs = vg.value - iso;
        if (fs == 0.0) break;
        if ((fs < 0.0) == (fa < 0.0)) {
          a = s;
          fa = fs;
        } else {
          b = s;
          fb = fs;
        }
        const double df = dot(grad, d);
        double next = df != 0.0 ? s - fs / df : 0.5 * (a + b);
        if (!(next > a && next < b)) next = 0.5 * (a + b);
        const double step = std::abs(next - s);
        s = next;
        if (step <= tol || b - a <= tol) break;
      }
      if (s < best) {
        best = s;
        bestSurface = i;
      }
    }
    sPrev = sk;
    fPrev = fk;
  }
  if (bestSurface < 0) return false;
  rs.sHit = s0 + best;
  rs.surface = bestSurface;
  rs.cell = c;
  rs.stencil = st;
  rs.haveStencil = true;
  rs.local = Vec3f(e + d * best);
  // The cell's trilinear corners (gradient "cell"): the voxels, not the coefficients.
  if (options_.coefficients) {
    VoxelReader& voxels = rs.voxels();
    for (int i = 0; i < 8; ++i) rs.corners.v[i] = voxels(c.x + (i & 1), c.y + ((i >> 1) & 1), c.z + (i >> 2));
  } else {
    rs.corners = cornersOf(st);
  }
  return true;
}

template <class T>
bool IsoTracer::walkSegments(Ray3& rs, double s0, double s1) const {
  if (!rs.sel) return walkCells<T>(rs, {0, 0, 0}, space_.cellDims, s0, s1);
  SegmentIterator it;
  it.start(rs.r, space_.leaves, rs.sel, s0, s1);
  LeafSegment seg;
  while (it.next(seg, *rs.stats))
    if (walkLeaf<T>(rs, seg)) return true;
  return false;
}

// An active leaf: the cells the ray crosses in the segment. A leaf that is one 8³ block (all
// but the last along an axis) first clips the segment to the box of the block's set cells,
// with the walk's crossing expressions, so the cells walked keep their exact segments.
template <class T>
bool IsoTracer::walkLeaf(Ray3& rs, const LeafSegment& seg) const {
  const Vec3l& cLo = seg.cellLo;
  const Vec3l& cHi = seg.cellHi;
  if (!space_.leaves.regular(seg.leaf)) return walkCells<T>(rs, cLo, cHi, seg.s0, seg.s1);
  const ValueSelector::BlockCells bc = rs.sel->blockCells<T>(seg.leaf);  // a regular leaf is block `leaf`
  if (bc.box == 0) return false;
  Vec3l lo, hi;
  double sa = seg.s0, sb = seg.s1;
  if (!clipToCellBox(rs.r, bc.box, cLo, cHi, lo, hi, sa, sb)) return false;
  return walkCells<T>(rs, lo, hi, sa, sb);
}

// The cells of [lo, hi) along the ray in [s0, s1). Inside the hierarchy the block bits reject a
// cell before any voxel is loaded.
template <class T>
bool IsoTracer::walkCells(Ray3& rs, const Vec3l& lo, const Vec3l& hi, double s0, double s1) const {
  Dda<IndexRay, CellBounds> w(rs.r, CellBounds{}, 1, lo, hi, s0);
  const ValueSelector* sel = rs.sel;
  int64_t blockKey = -1;
  const std::atomic<uint64_t>* bits = nullptr;
  for (;;) {
    const double sc = w.segmentEnd(s1);
    if (sc > w.s) {
      bool candidate = true;
      const Vec3l& c = w.idx;
      if (sel) {
        const Vec3l b{c.x >> 3, c.y >> 3, c.z >> 3};
        const int64_t key = b.x + sel->blockDims().x * (b.y + sel->blockDims().y * b.z);
        if (key != blockKey) {
          blockKey = key;
          bits = sel->blockCells<T>(b).bits;
        }
        ++rs.stats->cellsVisited;
        candidate = ValueSelector::bitSet(bits, {c.x & 7, c.y & 7, c.z & 7});
        if (!candidate) ++rs.stats->cellsSkipped;
      }
      if (candidate && visitCell<T>(rs, c, w.s, sc, sel != nullptr)) return true;
    }
    if (!w.advance(s1)) return false;
  }
}

template <class T>
bool IsoTracer::visitCell(Ray3& rs, const Vec3l& c, double s0, double s1, bool bitSet) const {
  if (isTricubic(options_.filter)) return visitCubic(rs, c, s0, s1);
  if (!bitSet) ++rs.stats->cellsVisited;  // else walkCells counted it with its bit test
  const CellCorners cc = rs.cursor.template corners<T>(c);

  // Corner range; a cell with a non-finite corner is never intersected (defined behaviour).
  // With a single iso-value a set block bit already is this test's answer.
  float mn = -std::numeric_limits<float>::infinity(), mx = std::numeric_limits<float>::infinity();
  if (!(bitSet && isoCount_ == 1) && !cornersMayHit(cc, iso_, isoCount_, rs.checkFinite, mn, mx)) {
    ++rs.stats->cellsSkipped;
    return false;
  }
  ++rs.stats->cellsIntersected;

  const Vec3d e = rs.r.o + rs.r.d * s0 - Vec3d(c);
  const double len = s1 - s0;
  double best = kInf;
  int bestSurface = -1;
  if (options_.method == IsoMethod::kCardano) {
    double base4[4];
    cellCubic<double>(cc, e, rs.r.d, base4);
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
    cellCubic<float>(cc, Vec3f(e), Vec3f(rs.r.d), base4);
    const float lenf = float(len);
    const float tol = float(options_.tolerance * space_.minSpacing);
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
  rs.sHit = s0 + best;
  rs.surface = bestSurface;
  rs.corners = cc;
  rs.cell = c;
  rs.local = Vec3f(e + rs.r.d * best);
  return true;
}

}  // namespace brickray::render
