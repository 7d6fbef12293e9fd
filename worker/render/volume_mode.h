// What the sampled volume modes (dvr, mip/minip, xray) share as ModeRenderers: a VolumeTracer
// per level of detail the frame uses (lod.h), per-pixel start bounds, the pixel writer, the
// start of each ray and its integration span by span. Internal to worker/render (modes/).
#pragma once

#include <algorithm>
#include <memory>
#include <optional>
#include <vector>

#include "worker/render/lod.h"
#include "worker/render/prefiltered.h"
#include "worker/render/render_mode.h"
#include "worker/render/renderer.h"
#include "worker/render/start_bounds.h"
#include "worker/render/volume_tracer.h"

namespace brickray::render {

class VolumeModeBase : public ModeRenderer {
 public:
  const ValueSelector* selector() const override { return primary().selector(); }

 protected:
  // Creates the tracers for these options (one per level the plan uses, each on that level's
  // source, the transfer function's opacity kept per level-0 length) and, where the mode has
  // them, the start bounds (the least over the levels).
  Status setUp(FrameSetup& setup, const PixelWriter& writer, VolumeTracerOptions options,
               std::shared_ptr<const TransferFunction> tf) {
    writer_ = writer;
    const bool hierarchy = setup.options.useHierarchy;
    options.filter = setup.scene.filter;
    options.gradient = setup.scene.gradient;
    // Levels that cannot contribute are dropped by their trilinear ranges (the tricubic
    // filters keep every level: their ranges are the dilated ones).
    if (hierarchy && setup.scene.filter == FilterMode::kTrilinear)
      setup.lod.dropEmptyLevels(setup.source, setup.scene.timestep, setup.camera,
                                [&](const MinMaxGrid& g) -> LodPlan::NodeTest {
                                  return [test = VolumeTracer::rangeTest(options, tf, g)](
                                             const MinMaxGrid& grid, int l, const Vec3l& n) {
                                    return test(grid.nodeMin(l, n), grid.nodeMax(l, n));
                                  };
                                });
    lod_ = setup.lod;
    options.skipping = hierarchy;
    options.cache = setup.options.cache;
    options.kernels = setup.options.kernels;
    const Vec3d sp0 = setup.source.info().spacing();
    width_ = setup.camera.width();
    tracers_.resize(size_t(lod_.levelCount()));
    for (int k = 0; k < lod_.levelCount(); ++k) {
      if (!lod_.used(k)) continue;
      VolumeTracerOptions o = options;
      if (setup.options.opacityUnit > 0.0) o.opacityUnit = setup.options.opacityUnit;
      else if (k > 0) o.opacityUnit = std::min({sp0.x, sp0.y, sp0.z});
      if (setup.scene.filter == FilterMode::kTricubicPrefiltered) {
        auto coef = prefilteredVolume(setup.source.level(k), setup.scene.timestep, setup.options.cache);
        if (!coef) return coef.error();
        o.coefficients = *coef;
      }
      auto tracer = VolumeTracer::create(setup.source.level(k), setup.scene.timestep, o, tf);
      if (!tracer) return tracer.error();
      tracers_[size_t(k)].emplace(std::move(tracer).value());
      if (primary_ < 0) primary_ = k;
      keepLeastBounds(startBounds_, tracers_[size_t(k)]->startBounds(setup.camera));
    }
    if (lod_.uniform()) primary_ = lod_.uniformLevel();
    packets_ = setup.options.packets && (primary().packetsApply() || primary().extremumStreamApplies());
    return okStatus();
  }
  // The factory's last step: the tracers for these options, then the mode as a ModeRenderer.
  template <class Mode>
  static Result<std::unique_ptr<ModeRenderer>> finish(std::unique_ptr<Mode> m, FrameSetup& setup,
                                                      const PixelWriter& writer, const VolumeTracerOptions& o,
                                                      std::shared_ptr<const TransferFunction> tf) {
    if (Status s = m->setUp(setup, writer, o, std::move(tf)); !s) return s.error();
    return std::unique_ptr<ModeRenderer>(std::move(m));
  }
  // A pixel's ray (counted), with nothing contributing before tMin; rc is the ray in the
  // primary level's index space (the only level of a uniform plan).
  struct RayStart {
    const Ray* ray;
    double jitter;
    VolumeTracer::RayContext rc;
    double tMin;
  };
  // A ray the start bounds cull (no active leaf projects onto its pixel) is not set up at all:
  // rc.inside is false and it is not counted as entering the volume (as iso counts).
  RayStart begin(const PixelRay& px, double jitter, RenderStats& st) const {
    RayStart r{&px.ray, jitter, VolumeTracer::RayContext{}, 0.0};
    ++st.raysCast;
    r.tMin = startBounds_.empty() ? 0.0 : double(startBounds_[size_t(px.y) * size_t(width_) + size_t(px.x)]);
    if (r.tMin == kInf) {
      ++st.raysCulled;
      return r;
    }
    r.rc = primary().prepare(px.ray, jitter);
    if (r.rc.inside) ++st.raysEnteringVolume;
    return r;
  }
  // The rays of a batch of pixels that stream through the SIMD lanes.
  struct StreamBatch {
    VolumeTracer::RayContext rc[kMaxPixelBatch];
    double ta[kMaxPixelBatch];
    RayAccumulator acc[kMaxPixelBatch];
  };
  // Neighbouring pixels px[0, n) stream when packets are on, there is more than one, the level
  // of detail is uniform and none has slices (`applies`: the mode's stream serves the tracer):
  // then they are begun at their centres into b and this returns true. Otherwise it renders them
  // one at a time and returns false.
  bool beginStream(const PixelRay* px, int n, bool applies, Image& img, StreamBatch& b, RenderStats& st) const {
    bool stream = packets_ && applies && n > 1 && lod_.uniform();
    for (int i = 0; i < n && stream; ++i) stream = px[i].sliceCount == 0;
    if (!stream) {
      for (int i = 0; i < n; ++i) renderPixel(px[i], img, st);
      return false;
    }
    for (int i = 0; i < n; ++i) {
      const RayStart start = begin(px[i], 0.5, st);
      b.rc[i] = start.rc;
      b.ta[i] = start.tMin;
    }
    return true;
  }
  // Runs sample(), which takes samples of level k, counting them as that level's.
  template <class Fn>
  static void onLevel(int k, RenderStats& st, Fn&& sample) {
    const int64_t before = st.samplesTaken;
    sample();
    st.levelSamples[size_t(k)] += st.samplesTaken - before;
  }
  // Integrates [ta, tb) (world t) of the ray into acc, span by span of the levels of detail.
  void integrate(const RayStart& r, double ta, double tb, RayAccumulator& acc, RenderStats& st) const {
    ta = std::max(ta, r.tMin);
    if (lod_.uniform()) {
      onLevel(primary_, st, [&] { primary().integrate(r.rc, ta, tb, acc, st); });
      return;
    }
    LevelSpan spans[LodPlan::kMaxLevels];
    const int n = lod_.spans(ta, tb, spans);
    for (int i = 0; i < n && !acc.done; ++i) {
      const int k = spans[i].level;
      const VolumeTracer& tr = tracer(k);
      onLevel(k, st, [&] {
        tr.integrate(k == primary_ ? r.rc : tr.prepare(*r.ray, r.jitter), spans[i].t0, spans[i].t1, acc, st);
      });
    }
  }
  const VolumeTracer& primary() const { return *tracers_[size_t(primary_)]; }
  const VolumeTracer& tracer(int level) const { return *tracers_[size_t(level)]; }

  PixelWriter writer_;
  LodPlan lod_;
  std::vector<std::optional<VolumeTracer>> tracers_;  // per level; set for the levels used
  int primary_ = -1;
  std::vector<float> startBounds_;  // dvr, xray with skipping: per pixel
  int width_ = 0;
  bool packets_ = false;  // the tracer's packet path serves neighbouring pixels
};

}  // namespace brickray::render
