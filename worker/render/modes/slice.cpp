// render.mode "slice": the slices (and surfaces) alone, composited front to back through the
// transfer function over the background.
#include "worker/render/render_mode.h"

namespace brickray::render {
namespace {

class SliceMode final : public ModeRenderer {
 public:
  static Result<std::unique_ptr<ModeRenderer>> make(FrameSetup&, const PixelWriter& writer) {
    auto m = std::unique_ptr<SliceMode>(new SliceMode);
    m->writer_ = writer;
    return std::unique_ptr<ModeRenderer>(std::move(m));
  }

  void renderPixel(const PixelRay& px, Image& img, RenderStats& st) const override {
    ++st.raysCast;
    RayAccumulator acc;
    for (int i = 0; i < px.sliceCount && acc.transmittance > 0.0f; ++i) {
      if (acc.depth == RayAccumulator::kInfDepth() && px.slices[i].setsDepth) acc.depth = px.slices[i].t;
      acc.composite(px.slices[i].color, px.slices[i].alpha);
    }
    writer_.write(img, px.x, px.y, acc.color, acc.transmittance, acc.depth, false);
  }

  std::string describe() const override { return "slice"; }

 private:
  SliceMode() = default;
  PixelWriter writer_;
};

}  // namespace

void registerMode_slice(ModeRegistry& r) { r.add(RenderMode::kSlice, &SliceMode::make); }

}  // namespace brickray::render
