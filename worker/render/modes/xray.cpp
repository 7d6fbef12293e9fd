// render.mode "xray": the transmittance exp(−∫μ) of a white backlight through the volume,
// μ(v) = max(0, muScale·(v − valueOffset)) per world unit; slices lit through the volume behind
// them and absorbed by the volume in front. Value channel: ∫μ along the ray.
#include <cmath>
#include <cstdio>

#include "worker/render/volume_mode.h"

namespace brickray::render {
namespace {

class XrayMode final : public VolumeModeBase {
 public:
  static Result<std::unique_ptr<ModeRenderer>> make(FrameSetup& setup, const PixelWriter& writer) {
    const Scene& scene = setup.scene;
    auto m = std::unique_ptr<XrayMode>(new XrayMode);
    VolumeTracerOptions o;
    o.mode = VolumeMode::kXray;
    o.step = scene.xray.step;
    o.muScale = scene.xray.muScale;
    o.valueOffset = scene.xray.valueOffset;
    return finish(std::move(m), setup, writer, o, nullptr);
  }

  bool valueChannel() const override { return true; }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    const RayStart start = begin(px, 0.5, st);
    const VolumeTracer::RayContext& rc = start.rc;
    RayAccumulator acc;
    double depth = kInf;
    betweenSlices(px, acc, depth, false, [&](double ta, double tb) {
      const double before = acc.optical;
      integrate(start, ta, tb, acc, st);
      acc.transmittance *= float(std::exp(-(acc.optical - before)));
      if (depth == kInf) depth = acc.depth;
    });
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, depth, true);
    img.value[size_t(px.y) * size_t(img.width) + size_t(px.x)] = rc.inside ? float(acc.optical) : 0.0f;
  }

  // Neighbouring pixels without slices stream through the SIMD lanes (uniform level of detail):
  // the same pixels as one at a time.
  void renderPixels(const PixelRay* px, int n, Image& img, RenderStats& st) const override {
    StreamBatch b;
    if (!beginStream(px, n, true, img, b, st)) return;
    const VolumeTracer::RayContext* rc = b.rc;
    RayAccumulator* acc = b.acc;
    onLevel(primary_, st, [&] { primary().integrateStream(rc, b.ta, nullptr, acc, n, st); });
    for (int i = 0; i < n; ++i) {
      acc[i].transmittance *= float(std::exp(-acc[i].optical));
      writer_.write(img, px[i].x, px[i].y, acc[i].color, acc[i].transmittance, acc[i].depth, true);
      img.value[size_t(px[i].y) * size_t(img.width) + size_t(px[i].x)] = rc[i].inside ? float(acc[i].optical) : 0.0f;
    }
  }

  std::string describe() const override {
    const VolumeTracerOptions& o = primary().options();
    char buf[160];
    std::snprintf(buf, sizeof buf, "xray, step %g voxel(s), mu = %g * (v - %g), clamped at 0", o.step, o.muScale,
                  o.valueOffset);
    return buf;
  }

 private:
  XrayMode() = default;
};

}  // namespace

void registerMode_xray(ModeRegistry& r) { r.add(RenderMode::kXray, &XrayMode::make); }

}  // namespace brickray::render
