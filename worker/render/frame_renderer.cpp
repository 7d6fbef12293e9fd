// FrameRenderer: one frame of any mode, tile by tile; each pixel's slices as layers in depth
// order, everything else by the scene's render mode.
#include <tbb/blocked_range.h>
#include <tbb/combinable.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>

#include "worker/render/renderer.h"

#include "common/memory.h"
#include "worker/render/cell_access.h"
#include "worker/render/prefiltered.h"

namespace brickray::render {

namespace {

constexpr int kMaxLayers = 64 + SurfaceGeometry::kMaxHits;  // slices (render.slices: at most 64) and surface hits
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

}  // namespace

Result<std::shared_ptr<const TransferFunction>> FrameSetup::transferFunction() {
  if (tf_) return tf_;
  double lo, hi;
  source.valueRange(lo, hi);
  if (options.cache) {
    auto tf = options.cache->transferFunction(scene.transferFunction, lo, hi);
    if (!tf) return tf.error();
    tf_ = std::move(tf).value();
  } else {
    auto tf = resolveTransferFunction(scene.transferFunction, lo, hi);
    if (!tf) return tf.error();
    tf_ = std::make_shared<const TransferFunction>(std::move(tf).value());
  }
  return tf_;
}

void PixelWriter::write(Image& img, int x, int y, const Vec3f& color, float transmittance, double depth,
                        bool whiteBacklight) const {
  Vec3f c = color;
  float alpha;
  if (whiteBacklight) {
    c += Vec3f(transmittance, transmittance, transmittance);
    alpha = 1.0f;
  } else {
    const float bgA = background[3];
    c += Vec3f(background[0], background[1], background[2]) * (transmittance * bgA);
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

void PixelWriter::writeBackground(Image& img, int x, int y) const {
  float* px = img.pixel(x, y);
  for (int i = 0; i < 4; ++i) px[i] = background[i];
  img.depthAt(x, y) = std::numeric_limits<float>::infinity();
}

void ModeRegistry::add(RenderMode mode, ModeFactory factory) { modes_.emplace_back(mode, factory); }

ModeFactory ModeRegistry::find(RenderMode mode) const {
  for (const auto& [m, f] : modes_)
    if (m == mode) return f;
  return nullptr;
}

Result<FrameRenderer> FrameRenderer::create(const Scene& scene, BrickSource& source, const FrameOptions& options) {
  const ModeFactory factory = ModeRegistry::instance().find(scene.mode);
  if (!factory) return invalidArgument(std::string("render.mode '") + renderModeName(scene.mode) + "' has no renderer");
  if (options.tileSize < 1) return invalidArgument("tile size must be at least 1, got " + std::to_string(options.tileSize));
  // A target is turned into settings before a frame is made (common/quality_model.h: `brickray
  // render` and the master do it); a renderer given one would otherwise render the scene's
  // settings as if they met it.
  if (scene.quality.given())
    return invalidArgument("render.quality.target: the settings for an error budget are chosen before a frame is "
                           "made (by `brickray render` or the master, from the volume's quality model); give the "
                           "settings instead (`brickray study` shows which meet the target)");
  if (scene.timestep < 0 || scene.timestep >= source.info().timesteps)
    return invalidArgument("volume.timestep " + std::to_string(scene.timestep) + " is out of range: the volume has " +
                           std::to_string(source.info().timesteps) + " time step(s)");
  auto camera = Camera::create(scene.camera, scene.width, scene.height);
  if (!camera) return camera.error();
  // The frame's float planes (RGBA, Z, and a value for mip/minip/xray) and an encoded copy,
  // refused up front when they cannot be allocated.
  const bool valuePlane =
      scene.mode == RenderMode::kMip || scene.mode == RenderMode::kMinIp || scene.mode == RenderMode::kXray;
  if (auto st = checkAllocatable(uint64_t(scene.width) * uint64_t(scene.height) * (valuePlane ? 7u : 6u) * sizeof(float),
                                 "image.width x image.height = " + std::to_string(scene.width) + "x" +
                                     std::to_string(scene.height));
      !st)
    return st.error();
  FrameRenderer fr(std::move(camera).value());
  fr.width_ = scene.width;
  fr.height_ = scene.height;
  fr.tileSize_ = options.tileSize;
  fr.tilesX_ = tilesAlong(scene.width, options.tileSize);
  fr.tilesY_ = tilesAlong(scene.height, options.tileSize);
  FrameSetup setup(scene, source, options, fr.camera_);

  if (!scene.slices.empty()) {
    auto tf = setup.transferFunction();
    if (!tf) return tf.error();
    fr.tf_ = std::move(tf).value();
    std::shared_ptr<const CoefficientVolume> coef;
    if (scene.filter == FilterMode::kTricubicPrefiltered) {
      auto c = prefilteredVolume(source, scene.timestep, options.cache);
      if (!c) return c.error();
      coef = *c;
    }
    fr.sampler_ = std::make_shared<VolumeSampler>(source, scene.timestep, scene.filter, std::move(coef));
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
  if (!scene.surfaces.empty()) {
    auto g = SurfaceLibrary::instance().geometryFor(scene.surfaces);
    if (!g) return g.error();
    fr.surfaces_ = std::move(g).value();
    for (const SurfaceDesc& s : scene.surfaces) {
      fr.surfaceOpaque_.push_back(s.opacity >= 1.0f);
      fr.surfaceColor_.push_back(s.color);
      fr.surfaceOpacity_.push_back(s.opacity);
      fr.anyTransparent_ = fr.anyTransparent_ || s.opacity < 1.0f;
    }
  }
  PixelWriter writer;
  for (int i = 0; i < 4; ++i) writer.background[i] = scene.background[i];
  auto mode = factory(setup, writer);
  if (!mode) return mode.error();
  fr.mode_ = std::move(mode).value();
  fr.normals_ = options.normals && scene.mode == RenderMode::kIso;
  fr.lod_ = setup.lod;  // as the mode left it (without the levels no ray can find anything on)
  if (scene.lod.wait == LodWait::kResident && fr.lod_.levelCount() > 1) {
    fr.progressive_ = true;
    fr.scene_ = std::make_shared<const Scene>(scene);
    fr.source_ = &source;
    fr.options_ = options;
    fr.writer_ = writer;
    for (int s = 1; s < fr.lod_.levelCount(); ++s) fr.coarser_.push_back(std::make_unique<Coarser>());
  }
  return fr;
}

const ModeRenderer* FrameRenderer::coarser(int s) const {
  Coarser& c = *coarser_[size_t(s - 1)];
  std::call_once(c.once, [&] {
    FrameSetup setup(*scene_, *source_, options_, camera_);
    setup.lod = lod_.coarsened(s);
    auto m = ModeRegistry::instance().find(scene_->mode)(setup, writer_);
    if (m) c.mode = std::move(m).value();
  });
  return c.mode.get();
}

void FrameRenderer::renderResident(const PixelRay* px, int n, Image& img, RenderStats& st) const {
  const int last = lod_.levelCount() - 1;
  for (int s = 0; s <= last; ++s) {
    const ModeRenderer* mode = s == 0 ? mode_.get() : coarser(s);
    if (!mode) break;
    // The coarsest level is waited for (one brick for a pyramid made down to one brick).
    residentOnly = ResidentOnly{s < last, false};
    RenderStats attempt;
    mode->renderPixels(px, n, img, attempt);
    const bool missed = residentOnly.missed;
    residentOnly = ResidentOnly{};
    if (!missed) {
      if (s > 0) attempt.raysCoarsened += n;
      st += attempt;
      return;
    }
  }
  // A coarser mode could not be made: wait for the bricks.
  mode_->renderPixels(px, n, img, st);
}

Image FrameRenderer::makeImage() const {
  Image img(width_, height_);
  if (mode_->valueChannel()) img.value.assign(img.pixelCount(), kNaN);
  if (normals_) img.normal.assign(img.pixelCount() * 3, kNaN);
  return img;
}

// The slices a ray meets inside the volume and its surface hits, as layers sorted front to
// back (a slice before a surface hit at the same t).
int FrameRenderer::layers(const Ray& ray, SliceLayer* layers) const {
  int n = 0;
  for (const Plane& p : slices_) {
    const double den = dot(ray.dir, p.normal);
    if (den == 0.0) continue;
    const double t = dot(p.point - ray.org, p.normal) / den;
    if (!(t >= 0.0) || !std::isfinite(t)) continue;
    float v;
    if (!sampler_->valueAt(ray.org + ray.dir * t, v)) continue;
    SliceLayer l{t, tf_->color(v), p.opacity, false, true};
    int i = n++;
    while (i > 0 && layers[i - 1].t > t) {
      layers[i] = layers[i - 1];
      --i;
    }
    layers[i] = l;
  }
  if (surfaces_) {
    SurfaceHit hits[SurfaceGeometry::kMaxHits];
    const int h = surfaces_->hits(ray, surfaceOpaque_.data(), anyTransparent_, hits);
    for (int k = 0; k < h; ++k) {
      const SurfaceHit& s = hits[k];
      const bool opaque = surfaceOpaque_[s.surface] != 0;
      SliceLayer l{s.t, shade(surfaceColor_[s.surface], s.normal, ray.dir), surfaceOpacity_[s.surface], opaque, opaque};
      int i = n++;
      while (i > 0 && layers[i - 1].t > l.t) {
        layers[i] = layers[i - 1];
        --i;
      }
      layers[i] = l;
    }
  }
  return n;
}

void FrameRenderer::renderTile(int tile, Image& img, RenderStats& st, bool exact) const {
  const bool resident = progressive_ && !exact;
  auto render = [&](const PixelRay* p, int count) {
    if (resident)
      renderResident(p, count, img, st);
    else
      mode_->renderPixels(p, count, img, st);
  };
  const PixelRect r = tileRect(width_, height_, tileSize_, tile);
  // Blocks of 4x2 neighbouring pixels, row by row, handed to the mode a batch at a time: a
  // block when pixels have slice layers (each its own), else up to kMaxPixelBatch pixels.
  constexpr int kPw = 4, kPh = 2;
  const bool layered = !slices_.empty() || surfaces_;
  // Opaque surfaces without slices: at most one layer per pixel, so the mode's packets keep
  // their full batches (a volume mode streams the pixels whose one layer is an opaque hit).
  const bool single = slices_.empty() && surfaces_ && !anyTransparent_;
  const int batch = layered && !single ? kPw * kPh : kMaxPixelBatch;
  SliceLayer layerStore[kPw * kPh][kMaxLayers];
  SliceLayer singleStore[kMaxPixelBatch][1];
  PixelRay px[kMaxPixelBatch];
  int n = 0;
  for (int y0 = r.y; y0 < r.y + r.height; y0 += kPh)
    for (int x0 = r.x; x0 < r.x + r.width; x0 += kPw) {
      for (int y = y0; y < std::min(y0 + kPh, r.y + r.height); ++y)
        for (int x = x0; x < std::min(x0 + kPw, r.x + r.width); ++x) {
          PixelRay& p = px[n];
          p.x = x;
          p.y = y;
          p.ray = camera_.generateRay(x, y);
          SliceLayer* store = !layered ? nullptr : single ? singleStore[n] : layerStore[n];
          p.slices = store;
          p.sliceCount = layered ? layers(p.ray, store) : 0;
          ++n;
        }
      if (n + kPw * kPh > batch) {
        render(px, n);
        n = 0;
      }
    }
  if (n > 0) render(px, n);
  if (resident) source_->requestMissing();
}

Result<FrameResult> renderFrame(const Scene& scene, BrickSource& source, const FrameOptions& options) {
  // The frame's time includes its set-up (start bounds, and the grid when first needed).
  const auto start = std::chrono::steady_clock::now();
  auto fr = FrameRenderer::create(scene, source, options);
  if (!fr) return fr.error();
  FrameResult result;
  result.image = fr->makeImage();
  resetBrickTouches(source);
  tbb::combinable<RenderStats> stats;
  std::vector<uint8_t> coarse(size_t(fr->tileCount()), 0);  // tiles with rays coarser than their level
  tbb::parallel_for(tbb::blocked_range<int>(0, fr->tileCount(), 1), [&](const tbb::blocked_range<int>& r) {
    RenderStats& st = stats.local();
    for (int tile = r.begin(); tile < r.end(); ++tile) {
      const int64_t before = st.raysCoarsened;
      fr->renderTile(tile, result.image, st);
      coarse[size_t(tile)] = st.raysCoarsened > before;
    }
  });
  stats.combine_each([&](const RenderStats& s) { result.stats += s; });
  result.progressive = fr->progressive();
  if (result.progressive) {
    // The first pass is what a cluster shows first; the frame returned is the exact one: the
    // tiles with coarser rays again, waiting for their bricks.
    result.firstPassSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    result.firstPassCompleteness =
        result.stats.raysCast > 0 ? 1.0 - double(result.stats.raysCoarsened) / double(result.stats.raysCast) : 1.0;
    tbb::combinable<RenderStats> exact;
    tbb::parallel_for(tbb::blocked_range<int>(0, fr->tileCount(), 1), [&](const tbb::blocked_range<int>& r) {
      for (int tile = r.begin(); tile < r.end(); ++tile)
        if (coarse[size_t(tile)]) fr->renderTile(tile, result.image, exact.local(), true);
    });
    exact.combine_each([&](const RenderStats& s) {
      result.stats.samplesTaken += s.samplesTaken;
      result.exactPassRays += s.raysCast;
    });
  }
  result.renderSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  countBrickTouches(source, result.stats.levelBricks, RenderStats::kLevels);
  result.mode = fr->mode().describe();
  result.lod = fr->lod().describe();
  result.levels = fr->lod().levelCount();
  if (const ValueSelector* sel = fr->mode().selector()) result.selectorBytes = sel->bytes();
  if (fr->surfaces()) result.surfaces = fr->surfaces()->describe();
  return result;
}

}  // namespace brickray::render
