// Transfer functions: piecewise-linear colour and opacity over data values, for the volume
// render modes (DVR, slices). Colours are linear RGB like every colour of a scene; the
// built-in colour maps and ParaView presets, which are given in display (sRGB) values, are
// converted to linear when they are read.
#pragma once

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "common/error.h"
#include "common/vec.h"

namespace brickray {

struct TfColorPoint {
  double value = 0.0;  // data units
  Vec3f rgb;           // linear, in [0, 1]
};

struct TfOpacityPoint {
  double value = 0.0;  // data units
  float alpha = 0.0f;  // in [0, 1]
};

class TransferFunction {
 public:
  // Validates and builds. Points must be finite and sorted by value (equal values allowed: a
  // step), colours and opacities in [0, 1], neither list empty. `where` names the scene key
  // (e.g. "transferFunction") in the errors: "transferFunction.opacity[2]: values must not
  // decrease (0.5 after 0.7)".
  static Result<TransferFunction> create(std::vector<TfColorPoint> colors, std::vector<TfOpacityPoint> opacity,
                                         const std::string& where);

  // A built-in colour map (grayscale, viridis, cool-warm) spread over [lo, hi].
  static Result<std::vector<TfColorPoint>> builtinColormap(const std::string& name, double lo, double hi,
                                                           const std::string& where);
  static std::vector<std::string> builtinColormapNames();

  // A ParaView colour-map/opacity preset as ParaView exports it: a JSON array of objects (or
  // one object) with "RGBPoints" [x, r, g, b, ...] and optionally "Points" [x, alpha,
  // midpoint, sharpness, ...]; the preset named `name`, or the first one when `name` is empty.
  // Colours interpolate linearly between the preset's points (ParaView may interpolate in Lab
  // or Msh space; densely sampled presets look the same); midpoint/sharpness other than the
  // linear 0.5/0 are refused. Without "Points" the opacity is 1 everywhere. `source` names the
  // file in errors.
  static Result<TransferFunction> fromParaViewPreset(const std::string& jsonText, const std::string& name,
                                                     const std::string& source);

  // Piecewise-linear evaluation; constant beyond the first and last point.
  Vec3f color(double v) const;
  float opacity(double v) const;

  // An upper bound of the opacity over [a, b] (a ≤ b), in O(1): a range-maximum table over
  // 256 bins of the opacity points' span (each bin widened by its neighbours against rounding),
  // rebuilt only when the transfer function is. Never below the true maximum, which is what
  // space skipping needs; 0 means the whole range is transparent.
  float maxOpacity(double a, double b) const;
  // Whether the range-maximum table exists: it is built by the first maxOpacity() call, so a
  // mode that only colours through the transfer function (mip) never builds it.
  bool hasRangeMaxTable() const;

  const std::vector<TfColorPoint>& colorPoints() const { return colors_; }
  const std::vector<TfOpacityPoint>& opacityPoints() const { return opacity_; }

 private:
  static constexpr int kBins = 256;
  void buildRangeMax() const;
  int binOf(double v) const;

  std::vector<TfColorPoint> colors_;
  std::vector<TfOpacityPoint> opacity_;
  double binLo_ = 0.0, binScale_ = 0.0;  // bin = (v − lo)·scale
  // Sparse table [k][i] = max over bins i .. i+2^k−1, built once on first use (thread-safe;
  // shared by copies, which describe the same function).
  struct RangeMax {
    std::once_flag once;
    std::vector<std::vector<float>> table;
  };
  std::shared_ptr<RangeMax> rangeMax_ = std::make_shared<RangeMax>();
};

}  // namespace brickray
