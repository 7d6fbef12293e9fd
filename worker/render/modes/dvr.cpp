// render.mode "dvr": direct volume rendering through the transfer function, front to back,
// with early ray termination, optional gradient shading and per-pixel jitter, slices in depth
// order.
#include <cstdio>

#include "worker/render/volume_mode.h"

namespace brickray::render {
namespace {

// Deterministic per-pixel jitter in (0, 1): a 32-bit integer hash of the pixel (Wang/Jenkins
// style mixing), independent of tiles and threads.
double pixelJitter(int x, int y) {
  uint32_t h = uint32_t(x) * 0x9E3779B1u ^ (uint32_t(y) + 0x7F4A7C15u) * 0x85EBCA77u;
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return (double(h >> 8) + 0.5) / double(1u << 24);
}

class DvrMode final : public VolumeModeBase {
 public:
  static Result<std::unique_ptr<ModeRenderer>> make(FrameSetup& setup, const PixelWriter& writer) {
    const Scene& scene = setup.scene;
    auto tf = setup.transferFunction();
    if (!tf) return tf.error();
    auto m = std::unique_ptr<DvrMode>(new DvrMode);
    VolumeTracerOptions o;
    o.mode = VolumeMode::kDvr;
    o.step = scene.dvr.step;
    o.ertThreshold = scene.dvr.ertThreshold;
    o.earlyTermination = setup.options.earlyTermination;
    o.shading = scene.shading;
    m->jitter_ = scene.dvr.jitter;
    return finish(std::move(m), setup, writer, o, *tf);
  }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    const RayStart start = begin(px, jitter_ ? pixelJitter(px.x, px.y) : 0.5, st);
    RayAccumulator acc;
    double depth = kInf;
    betweenSlices(px, acc, depth, true, [&](double ta, double tb) {
      integrate(start, ta, tb, acc, st);
      if (depth == kInf) depth = acc.depth;
    });
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, depth, false);
  }

  // Neighbouring pixels without slices stream through the SIMD lanes: the same pixels as one
  // at a time.
  void renderPixels(const PixelRay* px, int n, Image& img, RenderStats& st) const override {
    // Pixels whose only layer is an opaque surface stream too, up to it (uniform level of
    // detail), and get the surface composited after.
    bool stream = packets_ && n > 1;
    for (int i = 0; i < n && stream; ++i)
      stream = px[i].sliceCount == 0 || (lod_.uniform() && px[i].sliceCount == 1 && px[i].slices[0].opaque);
    if (!stream) {
      for (int i = 0; i < n; ++i) renderPixel(px[i], img, st);
      return;
    }
    VolumeTracer::RayContext rc[kMaxPixelBatch];
    double ta[kMaxPixelBatch], tb[kMaxPixelBatch];
    RayAccumulator acc[kMaxPixelBatch];
    RayStart start[kMaxPixelBatch];
    for (int i = 0; i < n; ++i) {
      start[i] = begin(px[i], jitter_ ? pixelJitter(px[i].x, px[i].y) : 0.5, st);
      rc[i] = start[i].rc;
      ta[i] = start[i].tMin;
    }
    bool ends = false;  // some pixel ends at an opaque surface
    for (int i = 0; i < n; ++i) {
      tb[i] = px[i].sliceCount == 1 ? px[i].slices[0].t : kInf;
      ends = ends || px[i].sliceCount == 1;
    }
    if (lod_.uniform()) {
      onLevel(primary_, st, [&] { primary().integrateStream(rc, ta, ends ? tb : nullptr, acc, n, st); });
      if (ends) {
        // As renderPixel's betweenSlices: the span in front, then the surface at its depth.
        for (int i = 0; i < n; ++i) {
          if (px[i].sliceCount != 1) continue;
          const SliceLayer& l = px[i].slices[0];
          const double depth = acc[i].depth != kInf ? acc[i].depth : l.t;
          acc[i].composite(l.color, l.alpha);
          writer_.write(img, px[i].x, px[i].y, acc[i].color, acc[i].transmittance, depth, false);
        }
        for (int i = 0; i < n; ++i)
          if (px[i].sliceCount == 0)
            writer_.write(img, px[i].x, px[i].y, acc[i].color, acc[i].transmittance, acc[i].depth, false);
        return;
      }
    } else {
      // Level by level, front to back: each ray's span of the level (at most one: levels
      // grow along the ray; spans found once per ray), rays without one skipped.
      LevelSpan spans[kMaxPixelBatch][LodPlan::kMaxLevels];
      int count[kMaxPixelBatch], next[kMaxPixelBatch];
      for (int i = 0; i < n; ++i) {
        count[i] = lod_.spans(start[i].tMin, kInf, spans[i]);
        next[i] = 0;
      }
      for (int k = 0; k < lod_.levelCount(); ++k) {
        if (!lod_.used(k)) continue;
        bool any = false;
        for (int i = 0; i < n; ++i) {
          ta[i] = tb[i] = kInf;
          if (next[i] == count[i] || spans[i][next[i]].level != k) continue;
          const LevelSpan& sp = spans[i][next[i]++];
          ta[i] = sp.t0;
          tb[i] = sp.t1;
          rc[i] = k == primary_ ? start[i].rc : tracer(k).prepare(px[i].ray, start[i].jitter);
          any = true;
        }
        if (any) onLevel(k, st, [&] { tracer(k).integrateStream(rc, ta, tb, acc, n, st); });
      }
    }
    for (int i = 0; i < n; ++i)
      writer_.write(img, px[i].x, px[i].y, acc[i].color, acc[i].transmittance, acc[i].depth, false);
  }

  std::string describe() const override {
    const VolumeTracerOptions& o = primary().options();
    char buf[200];
    std::snprintf(buf, sizeof buf, "dvr, step %g voxel(s), early termination at %g%s, shading %s, jitter %s", o.step,
                  o.ertThreshold, o.ertThreshold >= 1.0 ? " (off)" : "",
                  o.shading ? "gradient blinn-phong" : "off (no gradients)", jitter_ ? "on" : "off");
    return buf;
  }

 private:
  DvrMode() = default;
  bool jitter_ = false;
};

}  // namespace

void registerMode_dvr(ModeRegistry& r) { r.add(RenderMode::kDvr, &DvrMode::make); }

}  // namespace brickray::render
