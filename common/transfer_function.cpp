#include "common/transfer_function.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <sstream>

#include "common/image.h"

namespace brickray {

namespace {

std::string num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

// Display (sRGB) control points of the built-in maps at 17 equally spaced positions, sampled
// from matplotlib's viridis and coolwarm (Moreland's diverging cool-to-warm).
constexpr float kViridis[17][3] = {
    {0.267004f, 0.004874f, 0.329415f}, {0.282327f, 0.094955f, 0.417331f}, {0.278826f, 0.175490f, 0.483397f},
    {0.258965f, 0.251537f, 0.524736f}, {0.229739f, 0.322361f, 0.545706f}, {0.199430f, 0.387607f, 0.554642f},
    {0.172719f, 0.448791f, 0.557885f}, {0.149039f, 0.508051f, 0.557250f}, {0.127568f, 0.566949f, 0.550556f},
    {0.120638f, 0.625828f, 0.533488f}, {0.157851f, 0.683765f, 0.501686f}, {0.246070f, 0.738910f, 0.452024f},
    {0.369214f, 0.788888f, 0.382914f}, {0.515992f, 0.831158f, 0.294279f}, {0.678489f, 0.863742f, 0.189503f},
    {0.845561f, 0.887322f, 0.099702f}, {0.993248f, 0.906157f, 0.143936f}};
constexpr float kCoolWarm[17][3] = {
    {0.229806f, 0.298718f, 0.753683f}, {0.304174f, 0.406945f, 0.845263f}, {0.383662f, 0.510183f, 0.917831f},
    {0.467678f, 0.605591f, 0.968546f}, {0.554312f, 0.690097f, 0.995516f}, {0.640828f, 0.760752f, 0.997846f},
    {0.724041f, 0.814910f, 0.975651f}, {0.800601f, 0.850358f, 0.930008f}, {0.867428f, 0.864377f, 0.862602f},
    {0.925563f, 0.825517f, 0.771136f}, {0.959518f, 0.766973f, 0.674145f}, {0.969683f, 0.690484f, 0.575138f},
    {0.956653f, 0.598034f, 0.477302f}, {0.921406f, 0.491420f, 0.383408f}, {0.865391f, 0.371128f, 0.295769f},
    {0.790562f, 0.231397f, 0.216242f}, {0.705673f, 0.015556f, 0.150233f}};

Vec3f srgbToLinear3(float r, float g, float b) { return {srgbToLinear(r), srgbToLinear(g), srgbToLinear(b)}; }

// Piecewise-linear interpolation over points sorted by value; constant beyond the ends.
template <class P, class Get>
auto interpolate(const std::vector<P>& pts, double v, Get get) {
  if (!(v > pts.front().value)) return get(pts.front());
  if (!(v < pts.back().value)) return get(pts.back());
  // First point strictly above v: v lies in [pts[i−1], pts[i]).
  const auto it = std::upper_bound(pts.begin(), pts.end(), v, [](double x, const P& p) { return x < p.value; });
  const P& b = *it;
  const P& a = *(it - 1);
  const double w = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1.0;
  return get(a) + (get(b) - get(a)) * float(w);
}

}  // namespace

Result<TransferFunction> TransferFunction::create(std::vector<TfColorPoint> colors,
                                                  std::vector<TfOpacityPoint> opacity, const std::string& where) {
  if (colors.empty()) return invalidArgument(where + ".colors: needs at least one point");
  if (opacity.empty()) return invalidArgument(where + ".opacity: needs at least one point");
  auto in01 = [](float x) { return x >= 0.0f && x <= 1.0f; };
  for (size_t i = 0; i < colors.size(); ++i) {
    const std::string key = where + ".colors[" + std::to_string(i) + "]";
    const TfColorPoint& p = colors[i];
    if (!std::isfinite(p.value)) return invalidArgument(key + ": value must be finite");
    if (!in01(p.rgb.x) || !in01(p.rgb.y) || !in01(p.rgb.z))
      return invalidArgument(key + ": r, g, b must be in [0, 1]");
    if (i > 0 && p.value < colors[i - 1].value)
      return invalidArgument(key + ": values must not decrease (" + num(p.value) + " after " +
                             num(colors[i - 1].value) + ")");
  }
  for (size_t i = 0; i < opacity.size(); ++i) {
    const std::string key = where + ".opacity[" + std::to_string(i) + "]";
    const TfOpacityPoint& p = opacity[i];
    if (!std::isfinite(p.value)) return invalidArgument(key + ": value must be finite");
    if (!in01(p.alpha)) return invalidArgument(key + ": alpha must be in [0, 1], got " + num(p.alpha));
    if (i > 0 && p.value < opacity[i - 1].value)
      return invalidArgument(key + ": values must not decrease (" + num(p.value) + " after " +
                             num(opacity[i - 1].value) + ")");
  }
  TransferFunction tf;
  tf.colors_ = std::move(colors);
  tf.opacity_ = std::move(opacity);
  const double lo = tf.opacity_.front().value, hi = tf.opacity_.back().value;
  tf.binLo_ = lo;
  tf.binScale_ = hi > lo ? kBins / (hi - lo) : 0.0;
  return tf;
}

std::vector<std::string> TransferFunction::builtinColormapNames() { return {"grayscale", "viridis", "cool-warm"}; }

Result<std::vector<TfColorPoint>> TransferFunction::builtinColormap(const std::string& name, double lo, double hi,
                                                                    const std::string& where) {
  if (!std::isfinite(lo) || !std::isfinite(hi) || hi < lo)
    return invalidArgument(where + ": colour-map range [" + num(lo) + ", " + num(hi) + "] is not a finite interval");
  std::vector<TfColorPoint> pts;
  if (name == "grayscale") {
    pts = {{lo, {0, 0, 0}}, {hi, {1, 1, 1}}};
    return pts;
  }
  const float(*table)[3] = name == "viridis" ? kViridis : name == "cool-warm" ? kCoolWarm : nullptr;
  if (!table) return invalidArgument(where + ": unknown colour map '" + name + "' (known: grayscale, viridis, cool-warm)");
  for (int i = 0; i < 17; ++i)
    pts.push_back({lo + (hi - lo) * i / 16.0, srgbToLinear3(table[i][0], table[i][1], table[i][2])});
  return pts;
}

Result<TransferFunction> TransferFunction::fromParaViewPreset(const std::string& jsonText, const std::string& name,
                                                              const std::string& source) {
  using nlohmann::json;
  const json doc = json::parse(jsonText, nullptr, /*allow_exceptions=*/false);
  if (doc.is_discarded()) return invalidArgument(source + ": not valid JSON");
  const json* preset = nullptr;
  if (doc.is_object()) {
    preset = &doc;
  } else if (doc.is_array()) {
    for (const json& p : doc)
      if (p.is_object() && (name.empty() || (p.contains("Name") && p["Name"].is_string() && p["Name"] == name))) {
        preset = &p;
        break;
      }
  }
  if (!preset)
    return invalidArgument(source + ": " + (name.empty() ? std::string("no preset object found")
                                                         : "no preset named '" + name + "'"));
  const std::string where = source + (preset->contains("Name") && (*preset)["Name"].is_string()
                                          ? " (preset '" + (*preset)["Name"].get<std::string>() + "')"
                                          : std::string());
  auto numbers = [&](const char* key, size_t group, std::vector<double>& out) -> Status {
    const json& a = (*preset)[key];
    if (!a.is_array()) return invalidArgument(where + ": " + key + " must be an array of numbers");
    for (size_t i = 0; i < a.size(); ++i) {
      if (!a[i].is_number()) return invalidArgument(where + ": " + key + "[" + std::to_string(i) + "] is not a number");
      out.push_back(a[i].get<double>());
    }
    if (out.empty() || out.size() % group != 0)
      return invalidArgument(where + ": " + key + " must hold groups of " + std::to_string(group) + " numbers, got " +
                             std::to_string(out.size()));
    return okStatus();
  };
  if (!preset->contains("RGBPoints")) return invalidArgument(where + ": has no RGBPoints");
  std::vector<double> rgb;
  if (auto st = numbers("RGBPoints", 4, rgb); !st) return st.error();
  std::vector<TfColorPoint> colors;
  for (size_t i = 0; i < rgb.size(); i += 4) {
    for (size_t c = 1; c < 4; ++c)
      if (!(rgb[i + c] >= 0.0 && rgb[i + c] <= 1.0))
        return invalidArgument(where + ": RGBPoints[" + std::to_string(i + c) + "] = " + num(rgb[i + c]) +
                               " is outside [0, 1]");
    colors.push_back({rgb[i], srgbToLinear3(float(rgb[i + 1]), float(rgb[i + 2]), float(rgb[i + 3]))});
  }
  std::vector<TfOpacityPoint> opacity;
  if (preset->contains("Points")) {
    std::vector<double> pts;
    if (auto st = numbers("Points", 4, pts); !st) return st.error();
    for (size_t i = 0; i < pts.size(); i += 4) {
      if (pts[i + 2] != 0.5 || pts[i + 3] != 0.0)
        return unimplemented(where + ": Points[" + std::to_string(i + 2) + "..]: midpoint " + num(pts[i + 2]) +
                             " / sharpness " + num(pts[i + 3]) + " (only linear segments, 0.5 / 0, are supported)");
      opacity.push_back({pts[i], float(pts[i + 1])});
    }
  } else {
    opacity = {{colors.front().value, 1.0f}};
  }
  return create(std::move(colors), std::move(opacity), where);
}

Vec3f TransferFunction::color(double v) const {
  return interpolate(colors_, v, [](const TfColorPoint& p) { return p.rgb; });
}

float TransferFunction::opacity(double v) const {
  return interpolate(opacity_, v, [](const TfOpacityPoint& p) { return p.alpha; });
}

int TransferFunction::binOf(double v) const {
  const double b = std::floor((v - binLo_) * binScale_);
  return int(std::min(std::max(b, 0.0), double(kBins - 1)));
}

bool TransferFunction::hasRangeMaxTable() const { return !rangeMax_->table.empty(); }

void TransferFunction::buildRangeMax() const {
  const double lo = opacity_.front().value, hi = opacity_.back().value;
  // Per bin: the maximum of a piecewise-linear function over an interval is at its ends or
  // at a point inside it.
  std::vector<float> bins(kBins);
  const double width = hi > lo ? (hi - lo) / kBins : 0.0;
  for (int i = 0; i < kBins; ++i) bins[size_t(i)] = std::max(opacity(lo + width * i), opacity(lo + width * (i + 1)));
  for (const TfOpacityPoint& p : opacity_) {
    float& b = bins[size_t(binOf(p.value))];
    b = std::max(b, p.alpha);
    // A point on a bin boundary also bounds the bin below it.
    const int below = binOf(p.value) - 1;
    if (below >= 0 && lo + width * (below + 1) >= p.value) bins[size_t(below)] = std::max(bins[size_t(below)], p.alpha);
  }
  // Rounding in binOf can put a value one bin off the bin whose ends bound it: each bin also
  // takes its neighbours' maxima, so the bound holds whichever of the two a value lands in.
  std::vector<float> dilated(bins);
  for (int i = 0; i < kBins; ++i) {
    if (i > 0) dilated[size_t(i)] = std::max(dilated[size_t(i)], bins[size_t(i - 1)]);
    if (i + 1 < kBins) dilated[size_t(i)] = std::max(dilated[size_t(i)], bins[size_t(i + 1)]);
  }
  auto& table = rangeMax_->table;
  table.assign(1, dilated);
  for (int k = 1; (1 << k) <= kBins; ++k) {
    const std::vector<float>& prev = table.back();
    std::vector<float> next(size_t(kBins - (1 << k) + 1));
    for (size_t i = 0; i < next.size(); ++i) next[i] = std::max(prev[i], prev[i + (size_t(1) << (k - 1))]);
    table.push_back(std::move(next));
  }
}

float TransferFunction::maxOpacity(double a, double b) const {
  if (a > b) std::swap(a, b);
  // Beyond the points the opacity is constant: exact answers there (a range below the first
  // point must not pick up the first bin's widening).
  // A margin of 1e-6 of the span keeps values an interpolation rounding beyond [a, b] covered.
  const double lo = opacity_.front().value, hi = opacity_.back().value;
  const double margin = 1e-6 * std::max(1.0, hi - lo);
  if (b < lo - margin) return opacity_.front().alpha;
  if (a > hi + margin) return opacity_.back().alpha;
  float outside = 0.0f;
  if (a < lo) outside = std::max(outside, opacity_.front().alpha);
  if (b > hi) outside = std::max(outside, opacity_.back().alpha);
  const int i = binOf(std::max(a, lo)), j = binOf(std::min(b, hi));
  const int bl = std::min(i, j), bh = std::max(i, j);
  int k = 0;
  while ((2 << k) <= bh - bl + 1) ++k;
  std::call_once(rangeMax_->once, [&] { buildRangeMax(); });
  const auto& table = rangeMax_->table;
  return std::max({outside, table[size_t(k)][size_t(bl)], table[size_t(k)][size_t(bh - (1 << k) + 1)]});
}

}  // namespace brickray
