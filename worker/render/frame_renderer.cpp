// FrameRenderer: one frame of any mode, composited front to back per pixel from layers:
// iso-surface hits, slices, and the segments of a volume mode between slices.
#include <tbb/blocked_range.h>
#include <tbb/combinable.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>

#include "worker/render/renderer.h"
#include "worker/render/walk_common.h"

namespace brickray::render {

namespace {

constexpr int kMaxSlices = 64;
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
// Transparent iso-surfaces: stop when less than this much light gets through.
constexpr float kIsoOpaqueTransmittance = 1e-3f;
constexpr int kMaxIsoLayers = 256;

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

}  // namespace

struct FrameRenderer::Layer {
  double t;
  Vec3f color;
  float alpha;
};

Result<FrameRenderer> FrameRenderer::create(const Scene& scene, BrickSource& source, const FrameOptions& options) {
  const auto& modes = renderModeNames();
  if (std::find(modes.begin(), modes.end(), scene.mode) == modes.end())
    return invalidArgument("render.mode '" + scene.mode + "' is unknown");
  if (options.tileSize < 1) return invalidArgument("tile size must be at least 1, got " + std::to_string(options.tileSize));
  if (scene.timestep < 0 || scene.timestep >= source.info().timesteps)
    return invalidArgument("volume.timestep " + std::to_string(scene.timestep) + " is out of range: the volume has " +
                           std::to_string(source.info().timesteps) + " time step(s)");
  auto camera = Camera::create(scene.camera, scene.width, scene.height);
  if (!camera) return camera.error();
  FrameRenderer fr(std::move(camera).value());
  fr.mode_ = scene.mode;
  for (int i = 0; i < 4; ++i) fr.background_[i] = scene.background[i];
  fr.shading_ = scene.shading;
  fr.width_ = scene.width;
  fr.height_ = scene.height;
  fr.tileSize_ = options.tileSize;
  fr.tilesX_ = tilesAlong(scene.width, options.tileSize);
  fr.tilesY_ = tilesAlong(scene.height, options.tileSize);

  // The transfer function only where the mode colours through it (not for pure iso or xray).
  const bool needsTf = scene.mode == "dvr" || scene.mode == "mip" || scene.mode == "minip" || !scene.slices.empty();
  if (needsTf) {
    double lo, hi;
    source.valueRange(lo, hi);
    if (options.volumeCache) {
      auto tf = options.volumeCache->transferFunction(scene.transferFunction, lo, hi);
      if (!tf) return tf.error();
      fr.tf_ = std::move(tf).value();
    } else {
      auto tf = resolveTransferFunction(scene.transferFunction, lo, hi);
      if (!tf) return tf.error();
      fr.tf_ = std::make_shared<const TransferFunction>(std::move(tf).value());
    }
  }
  if (!scene.slices.empty()) {
    fr.sampler_.emplace(source, scene.timestep);
    const VolumeInfo& info = source.info();
    for (const SliceDesc& s : scene.slices) {
      Plane p;
      p.opacity = s.opacity;
      if (s.axis >= 0) {
        // The plane of constant index along the axis: through the index-space point, normal
        // to the other two axes' span (works for oblique volumes too).
        Vec3d ijk{0, 0, 0};
        ijk[s.axis] = s.index;
        p.point = info.indexToWorld(ijk);
        const Vec3d a = info.axes.column((s.axis + 1) % 3), b = info.axes.column((s.axis + 2) % 3);
        Vec3d n = cross(a, b);
        p.normal = n / length(n);
      } else {
        p.point = s.point;
        p.normal = s.normal;
      }
      fr.slices_.push_back(p);
    }
  }

  if (scene.mode == "iso") {
    std::vector<double> isoValues;
    for (const auto& s : scene.iso) {
      isoValues.push_back(s.value);
      fr.colors_.push_back(s.color);
      fr.isoOpacity_.push_back(s.opacity);
      fr.isoOpaque_ = fr.isoOpaque_ && s.opacity >= 1.0f;
    }
    TracerOptions topt;
    topt.method = scene.isoMethod;
    topt.useHierarchy = options.useHierarchy;
    topt.computeNormals = scene.shading;  // no gradients without shading
    topt.cache = options.cache;
    auto tracer = IsoTracer::create(source, scene.timestep, isoValues, topt);
    if (!tracer) return tracer.error();
    fr.iso_.emplace(std::move(tracer).value());
    const Vec3d sp = source.info().spacing();
    fr.isoEpsilon_ = 1e-4 * std::min({sp.x, sp.y, sp.z});
    // Start bounds per pixel, only when some ray can enter the volume (else the grid would be
    // built for nothing).
    if (options.useHierarchy && fr.iso_->volumeInView(fr.camera_)) fr.startBounds_ = fr.iso_->startBounds(fr.camera_);
  } else if (scene.mode != "slice") {
    VolumeTracerOptions vo;
    vo.skipping = options.useHierarchy;
    vo.cache = options.volumeCache;
    if (scene.mode == "dvr") {
      vo.mode = VolumeMode::kDvr;
      vo.step = scene.dvr.step;
      vo.ertThreshold = scene.dvr.ertThreshold;
      vo.earlyTermination = options.earlyTermination;
      vo.shading = scene.shading;
      fr.jitter_ = scene.dvr.jitter;
    } else if (scene.mode == "mip" || scene.mode == "minip") {
      vo.mode = scene.mode == "mip" ? VolumeMode::kMip : VolumeMode::kMinIp;
      vo.step = scene.mip.step;
      vo.exact = scene.mip.exact;
      fr.mipOpacityFromTf_ = !scene.transferFunction.opacity.empty();
      fr.valueChannel_ = true;
    } else {
      vo.mode = VolumeMode::kXray;
      vo.step = scene.xray.step;
      vo.muScale = scene.xray.muScale;
      vo.valueOffset = scene.xray.valueOffset;
      fr.valueChannel_ = true;
    }
    auto tracer = VolumeTracer::create(source, scene.timestep, vo, scene.mode == "dvr" ? fr.tf_ : nullptr);
    if (!tracer) return tracer.error();
    fr.volume_.emplace(std::move(tracer).value());
    fr.startBounds_ = fr.volume_->startBounds(fr.camera_);
  }
  return fr;
}

Image FrameRenderer::makeImage() const {
  Image img(width_, height_);
  if (valueChannel_) img.value.assign(img.pixelCount(), kNaN);
  return img;
}

// The slices a ray meets inside the volume, as layers sorted front to back.
int FrameRenderer::sliceLayers(const Ray& ray, Layer* layers) const {
  int n = 0;
  for (const Plane& p : slices_) {
    const double den = dot(ray.dir, p.normal);
    if (den == 0.0) continue;
    const double t = dot(p.point - ray.org, p.normal) / den;
    if (!(t >= 0.0) || !std::isfinite(t)) continue;
    float v;
    if (!sampler_->valueAt(ray.org + ray.dir * t, v)) continue;
    Layer l{t, tf_->color(v), p.opacity};
    int i = n++;
    while (i > 0 && layers[i - 1].t > t) {
      layers[i] = layers[i - 1];
      --i;
    }
    layers[i] = l;
  }
  return n;
}

// Composites the background behind the accumulated premultiplied colour (an opaque white
// backlight for xray) and writes the straight colour.
void FrameRenderer::writePixel(int x, int y, Image& img, const Vec3f& color, float transmittance, double depth,
                               bool whiteBacklight) const {
  Vec3f c = color;
  float alpha;
  if (whiteBacklight) {
    c += Vec3f(transmittance, transmittance, transmittance);
    alpha = 1.0f;
  } else {
    const float bgA = background_[3];
    c += Vec3f(background_[0], background_[1], background_[2]) * (transmittance * bgA);
    alpha = 1.0f - transmittance * (1.0f - bgA);
  }
  float* px = img.pixel(x, y);
  const float inv = alpha > 0.0f ? 1.0f / alpha : 0.0f;
  px[0] = c.x * inv;
  px[1] = c.y * inv;
  px[2] = c.z * inv;
  px[3] = alpha;
  img.depthAt(x, y) = float(depth);
}

void FrameRenderer::renderPixel(int x, int y, Image& img, RenderStats& st) const {
  const Ray ray = camera_.generateRay(x, y);
  Layer slices[kMaxSlices];
  const int ns = slices_.empty() ? 0 : sliceLayers(ray, slices);

  if (iso_) {
    double tMin = startBounds_.empty() ? 0.0 : double(startBounds_[size_t(y) * size_t(width_) + size_t(x)]);
    IsoHit h = iso_->trace(ray, st, tMin);
    auto isoColour = [&](const IsoHit& hit) {
      const Vec3f& base = colors_[size_t(hit.surface)];
      return shading_ ? shade(base, hit.normal, ray.dir) : base;
    };
    if (ns == 0 && isoOpaque_) {
      // The common case: the first hit is the pixel.
      float* px = img.pixel(x, y);
      if (h.hit) {
        const Vec3f c = isoColour(h);
        px[0] = c.x;
        px[1] = c.y;
        px[2] = c.z;
        px[3] = 1.0f;
        img.depthAt(x, y) = float(h.t);
      } else {
        for (int i = 0; i < 4; ++i) px[i] = background_[i];
        img.depthAt(x, y) = std::numeric_limits<float>::infinity();
      }
      return;
    }
    // Layers front to back: iso hits (each trace finds the next one past the last) and slices.
    RayAccumulator acc;
    int si = 0, isoLayers = 0;
    while (acc.transmittance > kIsoOpaqueTransmittance) {
      const bool takeIso = h.hit && (si >= ns || h.t <= slices[si].t);
      if (takeIso) {
        if (acc.depth == kInf) acc.depth = h.t;
        acc.composite(isoColour(h), isoOpacity_[size_t(h.surface)]);
        if (++isoLayers >= kMaxIsoLayers) h.hit = false;
        else h = iso_->trace(ray, st, std::max(tMin, h.t + isoEpsilon_));
      } else if (si < ns) {
        if (acc.depth == kInf) acc.depth = slices[si].t;
        acc.composite(slices[si].color, slices[si].alpha);
        ++si;
      } else {
        break;
      }
    }
    writePixel(x, y, img, acc.color, acc.transmittance, acc.depth, false);
    return;
  }

  if (!volume_) {  // slices alone
    ++st.raysCast;
    RayAccumulator acc;
    for (int i = 0; i < ns && acc.transmittance > 0.0f; ++i) {
      if (acc.depth == kInf) acc.depth = slices[i].t;
      acc.composite(slices[i].color, slices[i].alpha);
    }
    writePixel(x, y, img, acc.color, acc.transmittance, acc.depth, false);
    return;
  }

  const VolumeMode mode = volume_->mode();
  const VolumeTracer::RayContext rc = volume_->prepare(ray, jitter_ ? pixelJitter(x, y) : 0.5);
  ++st.raysCast;
  if (rc.inside) ++st.raysEnteringVolume;
  // Nothing contributes before the pixel's start bound (dvr, xray with skipping).
  const double tMin = startBounds_.empty() ? 0.0 : double(startBounds_[size_t(y) * size_t(width_) + size_t(x)]);
  if (tMin == kInf) ++st.raysCulled;
  RayAccumulator acc;
  bool anyValue = false;
  float value = 0.0f;  // mip/minip: the extremum over the whole ray
  double depth = kInf;
  double tPrev = 0.0;
  // A segment [tPrev, tb) of the volume mode, then the slice at tb (if any).
  for (int i = 0; i <= ns; ++i) {
    const double tb = i < ns ? slices[i].t : kInf;
    switch (mode) {
      case VolumeMode::kDvr: volume_->integrate(rc, std::max(tPrev, tMin), tb, acc, st); break;
      case VolumeMode::kXray: {
        const double before = acc.optical;
        volume_->integrate(rc, std::max(tPrev, tMin), tb, acc, st);
        acc.transmittance *= float(std::exp(-(acc.optical - before)));
        break;
      }
      case VolumeMode::kMip:
      case VolumeMode::kMinIp: {
        RayAccumulator seg;
        volume_->integrate(rc, tPrev, tb, seg, st);
        if (seg.any) {
          if (!anyValue || (mode == VolumeMode::kMip ? seg.extremum > value : seg.extremum < value)) value = seg.extremum;
          anyValue = true;
          if (depth == kInf) depth = seg.depth;
          acc.composite(tf_->color(seg.extremum), mipOpacityFromTf_ ? tf_->opacity(seg.extremum) : 1.0f);
        }
        break;
      }
    }
    if (mode != VolumeMode::kMip && mode != VolumeMode::kMinIp && depth == kInf) depth = acc.depth;
    if (i < ns) {
      if (depth == kInf) depth = slices[i].t;
      acc.composite(slices[i].color, slices[i].alpha);
      acc.done = acc.done || (mode == VolumeMode::kDvr && acc.transmittance <= 0.0f);
      tPrev = tb;
    }
  }
  writePixel(x, y, img, acc.color, acc.transmittance, depth, mode == VolumeMode::kXray);
  if (valueChannel_) {
    const size_t idx = size_t(y) * size_t(width_) + size_t(x);
    if (mode == VolumeMode::kXray)
      img.value[idx] = rc.inside ? float(acc.optical) : 0.0f;
    else
      img.value[idx] = anyValue ? value : kNaN;
  }
}

void FrameRenderer::renderTile(int tile, Image& img, RenderStats& st) const {
  const PixelRect r = tileRect(width_, height_, tileSize_, tile);
  for (int y = r.y; y < r.y + r.height; ++y)
    for (int x = r.x; x < r.x + r.width; ++x) renderPixel(x, y, img, st);
}

Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options) {
  // The frame's time includes its set-up (start bounds, and the grid when first needed).
  const auto start = std::chrono::steady_clock::now();
  auto fr = FrameRenderer::create(scene, source, options);
  if (!fr) return fr.error();
  FrameResult result;
  result.image = fr->makeImage();
  tbb::combinable<RenderStats> stats;
  tbb::parallel_for(tbb::blocked_range<int>(0, fr->tileCount(), 1), [&](const tbb::blocked_range<int>& r) {
    RenderStats& st = stats.local();
    for (int tile = r.begin(); tile < r.end(); ++tile) fr->renderTile(tile, result.image, st);
  });
  result.renderSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  stats.combine_each([&](const RenderStats& s) { result.stats += s; });
  return result;
}

}  // namespace brickray::render
