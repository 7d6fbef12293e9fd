// render.mode "mip" and "minip": the maximum (minimum) of the interpolant along the ray, sampled
// or exact per cell, coloured through the transfer function (opaque unless it has opacity
// points). With slices, each segment between them is a layer at its place. Value channel: the
// extremum over the whole ray (NaN where no sample was taken).
#include <cstdio>
#include <limits>
#include <string>

#include "worker/render/volume_mode.h"

namespace brickray::render {
namespace {

class MipMode final : public VolumeModeBase {
 public:
  template <VolumeMode M>
  static Result<std::unique_ptr<ModeRenderer>> make(FrameSetup& setup, const PixelWriter& writer) {
    const Scene& scene = setup.scene;
    auto tf = setup.transferFunction();
    if (!tf) return tf.error();
    auto m = std::unique_ptr<MipMode>(new MipMode);
    m->tf_ = *tf;
    m->opacityFromTf_ = !scene.transferFunction.opacity.empty();
    VolumeTracerOptions o;
    o.mode = M;
    o.step = scene.mip.step;
    o.exact = scene.mip.exact;
    return finish(std::move(m), setup, writer, o, nullptr);
  }

  bool valueChannel() const override { return true; }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    const RayStart start = begin(px, 0.5, st);
    const bool isMax = primary().mode() == VolumeMode::kMip;
    RayAccumulator acc;
    double depth = kInf;
    bool anyValue = false;
    float value = 0.0f;  // the extremum over the whole ray
    betweenSlices(px, acc, depth, false, [&](double ta, double tb) {
      RayAccumulator seg;
      integrate(start, ta, tb, seg, st);
      if (!seg.any) return;
      if (!anyValue || (isMax ? seg.extremum > value : seg.extremum < value)) value = seg.extremum;
      anyValue = true;
      if (depth == kInf) depth = seg.depth;
      acc.composite(tf_->color(seg.extremum), opacityFromTf_ ? tf_->opacity(seg.extremum) : 1.0f);
    });
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, depth, false);
    img.value[size_t(px.y) * size_t(img.width) + size_t(px.x)] =
        anyValue ? value : std::numeric_limits<float>::quiet_NaN();
  }

  // Neighbouring pixels without slices stream through the SIMD lanes (uniform level of detail,
  // sampled, with skipping): the same pixels as one at a time.
  void renderPixels(const PixelRay* px, int n, Image& img, RenderStats& st) const override {
    StreamBatch b;
    if (!beginStream(px, n, primary().extremumStreamApplies(), img, b, st)) return;
    const VolumeTracer::RayContext* rc = b.rc;
    RayAccumulator* acc = b.acc;
    onLevel(primary_, st, [&] { primary().extremumStream(rc, b.ta, nullptr, acc, n, st); });
    for (int i = 0; i < n; ++i) {
      RayAccumulator out;
      if (acc[i].any) out.composite(tf_->color(acc[i].extremum), opacityFromTf_ ? tf_->opacity(acc[i].extremum) : 1.0f);
      writer_.write(img, px[i].x, px[i].y, out.color, out.transmittance, acc[i].any ? acc[i].depth : kInf, false);
      img.value[size_t(px[i].y) * size_t(img.width) + size_t(px[i].x)] =
          acc[i].any ? acc[i].extremum : std::numeric_limits<float>::quiet_NaN();
    }
  }

  std::string describe() const override {
    const VolumeTracerOptions& o = primary().options();
    const std::string how = o.exact ? "exact extremum per cell segment" : "step " + std::to_string(o.step) + " voxel(s)";
    return std::string(o.mode == VolumeMode::kMip ? "mip" : "minip") + ", " + how;
  }

 private:
  MipMode() = default;
  std::shared_ptr<const TransferFunction> tf_;
  bool opacityFromTf_ = false;  // layer opacity from the transfer function
};

}  // namespace

void registerMode_mip(ModeRegistry& r) {
  r.add(RenderMode::kMip, &MipMode::make<VolumeMode::kMip>);
  r.add(RenderMode::kMinIp, &MipMode::make<VolumeMode::kMinIp>);
}

}  // namespace brickray::render
