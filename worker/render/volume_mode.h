// What the sampled volume modes (dvr, mip/minip, xray) share as ModeRenderers: their
// VolumeTracer, per-pixel start bounds, the pixel writer, and the start of each ray.
// Internal to worker/render (modes/).
#pragma once

#include <memory>
#include <optional>
#include <vector>

#include "worker/render/render_mode.h"
#include "worker/render/renderer.h"
#include "worker/render/volume_tracer.h"

namespace brickray::render {

class VolumeModeBase : public ModeRenderer {
 public:
  const ValueSelector* selector() const override { return tracer_->selector(); }

 protected:
  // Creates the tracer for these options and, where the mode has them, the start bounds.
  Status setUp(FrameSetup& setup, const PixelWriter& writer, VolumeTracerOptions options,
               std::shared_ptr<const TransferFunction> tf) {
    writer_ = writer;
    options.skipping = setup.options.useHierarchy;
    options.cache = setup.options.cache;
    options.kernels = setup.options.kernels;
    auto tracer = VolumeTracer::create(setup.source, setup.scene.timestep, options, std::move(tf));
    if (!tracer) return tracer.error();
    tracer_.emplace(std::move(tracer).value());
    startBounds_ = tracer_->startBounds(setup.camera);
    packets_ = setup.options.packets && tracer_->packetsApply();
    width_ = setup.camera.width();
    return okStatus();
  }
  // The factory's last step: the tracer for these options, then the mode as a ModeRenderer.
  template <class Mode>
  static Result<std::unique_ptr<ModeRenderer>> finish(std::unique_ptr<Mode> m, FrameSetup& setup,
                                                      const PixelWriter& writer, const VolumeTracerOptions& o,
                                                      std::shared_ptr<const TransferFunction> tf) {
    if (Status s = m->setUp(setup, writer, o, std::move(tf)); !s) return s.error();
    return std::unique_ptr<ModeRenderer>(std::move(m));
  }
  // The ray of a pixel in index space (counted), with nothing contributing before tMin.
  struct RayStart {
    VolumeTracer::RayContext rc;
    double tMin;
  };
  RayStart begin(const PixelRay& px, double jitter, RenderStats& st) const {
    RayStart r{tracer_->prepare(px.ray, jitter), 0.0};
    ++st.raysCast;
    if (r.rc.inside) ++st.raysEnteringVolume;
    r.tMin = startBounds_.empty() ? 0.0 : double(startBounds_[size_t(px.y) * size_t(width_) + size_t(px.x)]);
    if (r.tMin == kInf) ++st.raysCulled;
    return r;
  }

  PixelWriter writer_;
  std::optional<VolumeTracer> tracer_;
  std::vector<float> startBounds_;  // dvr, xray with skipping: per pixel
  int width_ = 0;
  bool packets_ = false;  // the tracer's packet path serves neighbouring pixels
};

}  // namespace brickray::render
