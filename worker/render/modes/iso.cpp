// render.mode "iso": iso-surfaces, opaque or transparent, with slices in depth order.
#include <algorithm>
#include <cstdio>
#include <optional>

#include "worker/render/cell_access.h"
#include "worker/render/iso_tracer.h"
#include "worker/render/lod.h"
#include "worker/render/prefiltered.h"
#include "worker/render/render_mode.h"
#include "worker/render/renderer.h"
#include "worker/render/start_bounds.h"

namespace brickray::render {
namespace {

// Transparent iso-surfaces: stop when less than this much light gets through.
constexpr float kIsoOpaqueTransmittance = 1e-3f;
constexpr int kMaxIsoLayers = 256;

class IsoMode final : public ModeRenderer {
 public:
  static Result<std::unique_ptr<ModeRenderer>> make(FrameSetup& setup, const PixelWriter& writer) {
    const Scene& scene = setup.scene;
    auto m = std::unique_ptr<IsoMode>(new IsoMode);
    m->writer_ = writer;
    m->shading_ = scene.shading;
    m->method_ = scene.isoMethod;
    m->filter_ = scene.filter;
    m->gradient_ = scene.gradient;
    char tol[48];
    std::snprintf(tol, sizeof tol, " (tolerance %.3g cells)", scene.isoTolerance);
    m->tolerance_ = tol;
    std::vector<double> values;
    for (const auto& s : scene.iso) {
      values.push_back(s.value);
      m->colors_.push_back(s.color);
      m->opacity_.push_back(s.opacity);
      m->opaque_ = m->opaque_ && s.opacity >= 1.0f;
    }
    const bool hierarchy = setup.options.useHierarchy;
    TracerOptions topt;
    topt.method = scene.isoMethod;
    topt.useHierarchy = hierarchy;
    topt.computeNormals = scene.shading || setup.options.normals;  // no gradients without shading
    topt.tolerance = scene.isoTolerance;
    topt.filter = scene.filter;
    topt.gradient = scene.gradient;
    topt.cache = setup.options.cache;
    // Levels without a crossing are dropped by their trilinear ranges (the tricubic filters
    // keep every level: their ranges are the dilated ones).
    if (hierarchy && scene.filter == FilterMode::kTrilinear) {
      std::vector<float> iso;
      for (double v : values) iso.push_back(float(v));  // as the tracer tests them
      setup.lod.dropEmptyLevels(setup.source, scene.timestep, setup.camera, [&iso](const MinMaxGrid&) {
        return LodPlan::NodeTest([iso](const MinMaxGrid& g, int l, const Vec3l& n) {
          return g.mayContainAny(l, n, iso.data(), int(iso.size()));
        });
      });
    }
    m->normals_ = setup.options.normals;
    m->lod_ = setup.lod;
    const LodPlan& lod = m->lod_;
    // A tracer per level the plan uses, and (auto) the level below each, which refines hits.
    std::vector<bool> need(size_t(lod.levelCount()), false);
    for (int k = 0; k < lod.levelCount(); ++k)
      if (lod.used(k)) {
        need[size_t(k)] = true;
        if (k > 0 && !lod.uniform()) need[size_t(k - 1)] = true;
      }
    m->tracers_.resize(need.size());
    m->voxel_.assign(need.size(), 0.0);
    m->primary_ = lod.uniform() ? lod.uniformLevel() : -1;
    for (int k = 0; k < lod.levelCount(); ++k) {
      if (!need[size_t(k)]) continue;
      // Coarse levels of an auto plan need the gradient at their hits (the grazing test).
      TracerOptions lopt = topt;
      lopt.computeNormals = topt.computeNormals || (k > 0 && !lod.uniform());
      if (scene.filter == FilterMode::kTricubicPrefiltered) {
        auto coef = prefilteredVolume(setup.source.level(k), scene.timestep, setup.options.cache);
        if (!coef) return coef.error();
        lopt.coefficients = *coef;
      }
      auto tracer = IsoTracer::create(setup.source.level(k), scene.timestep, values, lopt);
      if (!tracer) return tracer.error();
      m->tracers_[size_t(k)].emplace(std::move(tracer).value());
      const Vec3d sp = setup.source.level(k).info().spacing();
      m->voxel_[size_t(k)] = std::max({sp.x, sp.y, sp.z});
      if (!lod.used(k)) continue;  // refines hits only
      if (m->primary_ < 0) m->primary_ = k;
      // Start bounds per pixel (the least over the levels), only when some ray can enter the
      // volume (else the grid would be built for nothing).
      if (hierarchy && m->tracers_[size_t(k)]->volumeInView(setup.camera))
        keepLeastBounds(m->startBounds_, m->tracers_[size_t(k)]->startBounds(setup.camera));
    }
    const Vec3d sp = setup.source.info().spacing();
    m->epsilon_ = 1e-4 * std::min({sp.x, sp.y, sp.z});
    m->width_ = setup.camera.width();
    return std::unique_ptr<ModeRenderer>(std::move(m));
  }

  // The first hit at or beyond tMin: on the uniform level, or span by span of the levels of
  // detail. A hit on a coarse level k where the ray meets the surface at a grazing angle
  // (|cos| < kGrazing: silhouettes, where a coarse surface may be hit and the finer one
  // missed) is refined on level k − 1 within ±2 level-k voxels: the finer crossing replaces
  // it, and when there is none the search goes on behind it (at most kRefinements times per
  // span, then the coarse hit stands). Other coarse hits stand as found.
  static constexpr double kGrazing = 0.5;
  static constexpr int kRefinements = 4;
  IsoHit firstHit(const Ray& ray, double tMin, RenderStats& st) const {
    if (lod_.uniform()) {
      IsoHit h = tracers_[size_t(primary_)]->trace(ray, st, tMin);
      if (h.hit) ++st.levelHits[size_t(primary_)];
      return h;
    }
    LevelSpan spans[LodPlan::kMaxLevels];
    const int n = lod_.spans(tMin, kInf, spans);
    ++st.raysCast;
    if (tMin == kInf) ++st.raysCulled;
    bool entered = false;
    IsoHit h;
    int level = -1;
    for (int i = 0; i < n && !h.hit; ++i) {
      const int k = spans[i].level;
      double t0 = spans[i].t0;
      for (int tries = 0; tries <= kRefinements && !h.hit && t0 < spans[i].t1; ++tries) {
        h = tracers_[size_t(k)]->trace(ray, st, t0, spans[i].t1, false);
        entered = entered || h.entered;
        if (!h.hit) break;
        level = k;
        if (k == 0 || tries == kRefinements || std::abs(dot(h.normal, ray.dir)) >= kGrazing) break;
        const double d = 2.0 * voxel_[size_t(k)];
        const IsoHit r = tracers_[size_t(k - 1)]->trace(ray, st, std::max(tMin, h.t - d), h.t + d, false);
        if (r.hit) {
          h = r;
          level = k - 1;
          break;
        }
        t0 = h.t + d;  // the finer level has no surface here: look behind
        h.hit = false;
      }
    }
    if (entered) ++st.raysEnteringVolume;
    if (h.hit) {
      ++st.raysHit;
      ++st.levelHits[size_t(level)];
      if (!shading_ && !normals_) h.normal = Vec3d{0, 0, 0};
    }
    return h;
  }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    const double tMin =
        startBounds_.empty() ? 0.0 : double(startBounds_[size_t(px.y) * size_t(width_) + size_t(px.x)]);
    IsoHit h = firstHit(px.ray, tMin, st);
    auto colour = [&](const IsoHit& hit) {
      const Vec3f& base = colors_[size_t(hit.surface)];
      return shading_ ? shade(base, hit.normal, px.ray.dir) : base;
    };
    if (px.sliceCount == 0 && opaque_) {
      // The common case: the first hit is the pixel.
      if (!h.hit) {
        writer_.writeBackground(img, px.x, px.y);
        return;
      }
      const Vec3f c = colour(h);
      float* p = img.pixel(px.x, px.y);
      p[0] = c.x;
      p[1] = c.y;
      p[2] = c.z;
      p[3] = 1.0f;
      img.depthAt(px.x, px.y) = float(h.t);
      writeNormal(img, px, h);
      return;
    }
    // Layers front to back: iso hits (each trace finds the next one past the last), slices and
    // surface hits (an opaque one leaves no light: the loop ends there).
    if (h.hit) writeNormal(img, px, h);
    RayAccumulator acc;
    int si = 0, layers = 0;
    while (acc.transmittance > kIsoOpaqueTransmittance) {
      const bool takeIso = h.hit && (si >= px.sliceCount || h.t <= px.slices[si].t);
      if (takeIso) {
        if (acc.depth == kInf) acc.depth = h.t;
        acc.composite(colour(h), opacity_[size_t(h.surface)]);
        if (++layers >= kMaxIsoLayers)
          h.hit = false;
        else
          h = firstHit(px.ray, std::max(tMin, h.t + epsilon_), st);
      } else if (si < px.sliceCount) {
        if (acc.depth == kInf && px.slices[si].setsDepth) acc.depth = px.slices[si].t;
        acc.composite(px.slices[si].color, px.slices[si].alpha);
        ++si;
      } else {
        break;
      }
    }
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, acc.depth, false);
  }

  // The first hit's normal, where the image has the channel (FrameOptions::normals).
  static void writeNormal(Image& img, const PixelRay& px, const IsoHit& h) {
    if (img.normal.empty()) return;
    float* n = &img.normal[(size_t(px.y) * size_t(img.width) + size_t(px.x)) * 3];
    n[0] = float(h.normal.x);
    n[1] = float(h.normal.y);
    n[2] = float(h.normal.z);
  }

  std::string describe() const override {
    char buf[240];
    std::snprintf(buf, sizeof buf, "iso %zu value(s), method %s%s, filter %s, shading %s", colors_.size(),
                  isTricubic(filter_) ? "bracket+newton" : isoMethodName(method_),
                  method_ == IsoMethod::kMarmitt || isTricubic(filter_) ? tolerance_.c_str() : "",
                  filterModeName(filter_),
                  shading_ ? (std::string("blinn-phong (") + gradientModeName(gradient_) + " gradients at hits)").c_str()
                           : "off (no gradients)");
    return buf;
  }
  const ValueSelector* selector() const override {
    return startBounds_.empty() ? nullptr : tracers_[size_t(primary_)]->selector();
  }

 private:
  IsoMode() = default;
  PixelWriter writer_;
  LodPlan lod_;
  std::vector<std::optional<IsoTracer>> tracers_;  // per level (those the plan uses, and the ones below for refining)
  std::vector<double> voxel_;                       // per level: largest spacing
  int primary_ = -1;
  std::vector<Vec3f> colors_;
  std::vector<float> opacity_;
  FilterMode filter_ = FilterMode::kTrilinear;
  GradientMode gradient_ = GradientMode::kCell;
  std::string tolerance_;
  bool normals_ = false;    // FrameOptions::normals: hits keep their normals without shading
  bool opaque_ = true;      // every iso-surface opaque: the first hit is the pixel
  double epsilon_ = 1e-4;   // the next layer starts this far (world) past a hit
  bool shading_ = true;
  IsoMethod method_ = IsoMethod::kMarmitt;
  std::vector<float> startBounds_;  // per pixel; empty without the hierarchy
  int width_ = 0;
};

}  // namespace

void registerMode_iso(ModeRegistry& r) { r.add(RenderMode::kIso, &IsoMode::make); }

}  // namespace brickray::render
