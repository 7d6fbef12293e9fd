// render.mode "iso": iso-surfaces, opaque or transparent, with slices in depth order.
#include <algorithm>
#include <cstdio>
#include <optional>

#include "worker/render/cell_access.h"
#include "worker/render/iso_tracer.h"
#include "worker/render/render_mode.h"
#include "worker/render/renderer.h"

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
    std::vector<double> values;
    for (const auto& s : scene.iso) {
      values.push_back(s.value);
      m->colors_.push_back(s.color);
      m->opacity_.push_back(s.opacity);
      m->opaque_ = m->opaque_ && s.opacity >= 1.0f;
    }
    TracerOptions topt;
    topt.method = scene.isoMethod;
    topt.useHierarchy = setup.options.useHierarchy;
    topt.computeNormals = scene.shading;  // no gradients without shading
    topt.cache = setup.options.cache;
    auto tracer = IsoTracer::create(setup.source, scene.timestep, values, topt);
    if (!tracer) return tracer.error();
    m->tracer_.emplace(std::move(tracer).value());
    const Vec3d sp = setup.source.info().spacing();
    m->epsilon_ = 1e-4 * std::min({sp.x, sp.y, sp.z});
    // Start bounds per pixel, only when some ray can enter the volume (else the grid would be
    // built for nothing).
    if (setup.options.useHierarchy && m->tracer_->volumeInView(setup.camera))
      m->startBounds_ = m->tracer_->startBounds(setup.camera);
    m->width_ = setup.camera.width();
    return std::unique_ptr<ModeRenderer>(std::move(m));
  }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    const double tMin =
        startBounds_.empty() ? 0.0 : double(startBounds_[size_t(px.y) * size_t(width_) + size_t(px.x)]);
    IsoHit h = tracer_->trace(px.ray, st, tMin);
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
      return;
    }
    // Layers front to back: iso hits (each trace finds the next one past the last) and slices.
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
          h = tracer_->trace(px.ray, st, std::max(tMin, h.t + epsilon_));
      } else if (si < px.sliceCount) {
        if (acc.depth == kInf) acc.depth = px.slices[si].t;
        acc.composite(px.slices[si].color, px.slices[si].alpha);
        ++si;
      } else {
        break;
      }
    }
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, acc.depth, false);
  }

  std::string describe() const override {
    char buf[160];
    std::snprintf(buf, sizeof buf, "iso %zu value(s), method %s, shading %s", colors_.size(), isoMethodName(method_),
                  shading_ ? "blinn-phong (gradients at hits)" : "off (no gradients)");
    return buf;
  }
  const ValueSelector* selector() const override { return startBounds_.empty() ? nullptr : tracer_->selector(); }

 private:
  IsoMode() = default;
  PixelWriter writer_;
  std::optional<IsoTracer> tracer_;
  std::vector<Vec3f> colors_;
  std::vector<float> opacity_;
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
