// Exact evaluation of a transfer function's piecewise-linear opacity and colour in O(1)
// (typical), for the per-sample loops of the volume modes. Internal to worker/render.
#pragma once

#include <algorithm>
#include <array>
#include <cstdint>
#include <vector>

#include "common/transfer_function.h"
#include "worker/render/cell_access.h"

namespace brickray::render {

// Exact evaluation of the transfer function's piecewise-linear pieces in O(1) (typical): a
// table of 1024 bins over the points' span holds, per bin, a segment at or before the first
// one the bin's values can fall in; a short forward scan finds the segment.
struct TransferLookup {
  template <int N>
  struct Pwl {
    static constexpr int kBins = 1024;
    std::vector<float> x;
    std::vector<std::array<float, N>> y;
    float x0 = 0, xn = 0, scale = 0;
    std::vector<uint16_t> seg;

    void build() {
      x0 = x.front();
      xn = x.back();
      scale = xn > x0 ? float(kBins) / (xn - x0) : 0.0f;
      seg.assign(kBins, 0);
      invWidth.assign(x.size(), 0.0f);
      for (size_t j = 0; j + 1 < x.size(); ++j)
        if (x[j + 1] > x[j]) invWidth[j] = 1.0f / (x[j + 1] - x[j]);
      size_t i = 0;
      for (int b = 0; b < kBins; ++b) {
        // One bin of margin: rounding of (v − x0)·scale may put v one bin high.
        const float start = x0 + float(b - 1) / (scale > 0 ? scale : 1.0f);
        while (i + 1 < x.size() && x[i + 1] <= start) ++i;
        seg[size_t(b)] = uint16_t(std::min<size_t>(i, x.size() - 1));
      }
    }
    inline void eval(float v, float* out) const {
      if (!(v > x0)) {
        for (int c = 0; c < N; ++c) out[c] = y.front()[size_t(c)];
        return;
      }
      if (!(v < xn)) {
        for (int c = 0; c < N; ++c) out[c] = y.back()[size_t(c)];
        return;
      }
      const int b = std::min(int((v - x0) * scale), kBins - 1);
      size_t i = seg[size_t(b)];
      while (x[i + 1] <= v) ++i;
      const float w = (v - x[i]) * invWidth[i];
      for (int c = 0; c < N; ++c) out[c] = lerpf(y[i][size_t(c)], y[i + 1][size_t(c)], w);
    }
    std::vector<float> invWidth;  // 1 / (x[i+1] − x[i]) (0 for a step)
  };
  Pwl<1> opacity;
  Pwl<3> color;

  explicit TransferLookup(const TransferFunction& tf) {
    for (const auto& p : tf.opacityPoints()) {
      opacity.x.push_back(float(p.value));
      opacity.y.push_back({p.alpha});
    }
    for (const auto& p : tf.colorPoints()) {
      color.x.push_back(float(p.value));
      color.y.push_back({p.rgb.x, p.rgb.y, p.rgb.z});
    }
    opacity.build();
    color.build();
  }
};

}  // namespace brickray::render
