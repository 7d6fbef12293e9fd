#include "worker/study/plot.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>

namespace brickray::study {
namespace {

// 5x8 glyphs for ASCII 32..126, drawn for this file: one byte per row, top row first, bit 4 is
// the leftmost column. Capitals and digits use rows 0-6; row 7 holds descenders.
constexpr uint8_t kGlyphs[95][8] = {
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // ' '
    {0x04, 0x04, 0x04, 0x04, 0x04, 0x00, 0x04, 0x00},  // '!'
    {0x0A, 0x0A, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // '"'
    {0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A, 0x00},  // '#'
    {0x04, 0x0F, 0x14, 0x0E, 0x05, 0x1E, 0x04, 0x00},  // '$'
    {0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03, 0x00},  // '%'
    {0x0C, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0D, 0x00},  // '&'
    {0x04, 0x04, 0x08, 0x00, 0x00, 0x00, 0x00, 0x00},  // '\''
    {0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02, 0x00},  // '('
    {0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08, 0x00},  // ')'
    {0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00, 0x00},  // '*'
    {0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00, 0x00},  // '+'
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08},  // ','
    {0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00, 0x00},  // '-'
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C, 0x00},  // '.'
    {0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00, 0x00},  // '/'
    {0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E, 0x00},  // '0'
    {0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00},  // '1'
    {0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F, 0x00},  // '2'
    {0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E, 0x00},  // '3'
    {0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02, 0x00},  // '4'
    {0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E, 0x00},  // '5'
    {0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E, 0x00},  // '6'
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08, 0x00},  // '7'
    {0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E, 0x00},  // '8'
    {0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C, 0x00},  // '9'
    {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00, 0x00},  // ':'
    {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x04, 0x08, 0x00},  // ';'
    {0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02, 0x00},  // '<'
    {0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00, 0x00},  // '='
    {0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08, 0x00},  // '>'
    {0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04, 0x00},  // '?'
    {0x0E, 0x11, 0x01, 0x0D, 0x15, 0x15, 0x0E, 0x00},  // '@'
    {0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11, 0x00},  // 'A'
    {0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E, 0x00},  // 'B'
    {0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E, 0x00},  // 'C'
    {0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C, 0x00},  // 'D'
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F, 0x00},  // 'E'
    {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10, 0x00},  // 'F'
    {0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F, 0x00},  // 'G'
    {0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11, 0x00},  // 'H'
    {0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00},  // 'I'
    {0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C, 0x00},  // 'J'
    {0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11, 0x00},  // 'K'
    {0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F, 0x00},  // 'L'
    {0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11, 0x00},  // 'M'
    {0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11, 0x00},  // 'N'
    {0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E, 0x00},  // 'O'
    {0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10, 0x00},  // 'P'
    {0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D, 0x00},  // 'Q'
    {0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11, 0x00},  // 'R'
    {0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E, 0x00},  // 'S'
    {0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x00},  // 'T'
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E, 0x00},  // 'U'
    {0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04, 0x00},  // 'V'
    {0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A, 0x00},  // 'W'
    {0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11, 0x00},  // 'X'
    {0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04, 0x00},  // 'Y'
    {0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F, 0x00},  // 'Z'
    {0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E, 0x00},  // '['
    {0x00, 0x10, 0x08, 0x04, 0x02, 0x01, 0x00, 0x00},  // '\\'
    {0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E, 0x00},  // ']'
    {0x04, 0x0A, 0x11, 0x00, 0x00, 0x00, 0x00, 0x00},  // '^'
    {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F},  // '_'
    {0x08, 0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00},  // '`'
    {0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F, 0x00},  // 'a'
    {0x10, 0x10, 0x1E, 0x11, 0x11, 0x11, 0x1E, 0x00},  // 'b'
    {0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E, 0x00},  // 'c'
    {0x01, 0x01, 0x0F, 0x11, 0x11, 0x11, 0x0F, 0x00},  // 'd'
    {0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E, 0x00},  // 'e'
    {0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08, 0x00},  // 'f'
    {0x00, 0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E},  // 'g'
    {0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11, 0x00},  // 'h'
    {0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E, 0x00},  // 'i'
    {0x02, 0x00, 0x06, 0x02, 0x02, 0x02, 0x12, 0x0C},  // 'j'
    {0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12, 0x00},  // 'k'
    {0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E, 0x00},  // 'l'
    {0x00, 0x00, 0x1A, 0x15, 0x15, 0x15, 0x15, 0x00},  // 'm'
    {0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11, 0x00},  // 'n'
    {0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E, 0x00},  // 'o'
    {0x00, 0x00, 0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10},  // 'p'
    {0x00, 0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x01},  // 'q'
    {0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10, 0x00},  // 'r'
    {0x00, 0x00, 0x0F, 0x10, 0x0E, 0x01, 0x1E, 0x00},  // 's'
    {0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06, 0x00},  // 't'
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D, 0x00},  // 'u'
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04, 0x00},  // 'v'
    {0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A, 0x00},  // 'w'
    {0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00},  // 'x'
    {0x00, 0x00, 0x11, 0x11, 0x11, 0x0F, 0x01, 0x0E},  // 'y'
    {0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F, 0x00},  // 'z'
    {0x03, 0x04, 0x04, 0x08, 0x04, 0x04, 0x03, 0x00},  // '{'
    {0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x00},  // '|'
    {0x18, 0x04, 0x04, 0x02, 0x04, 0x04, 0x18, 0x00},  // '}'
    {0x00, 0x00, 0x08, 0x15, 0x02, 0x00, 0x00, 0x00},  // '~'
};

PlotColour srgb(float r, float g, float b) { return {srgbToLinear(r), srgbToLinear(g), srgbToLinear(b)}; }

// Colours are chosen in sRGB (how they look in the PNG) and stored linear, like renders.
const PlotColour kWhite = srgb(1.0f, 1.0f, 1.0f);
const PlotColour kInk = srgb(0.12f, 0.12f, 0.12f);
const PlotColour kMuted = srgb(0.40f, 0.40f, 0.40f);
const PlotColour kGrid = srgb(0.90f, 0.90f, 0.90f);
const PlotColour kOther = srgb(0.62f, 0.62f, 0.62f);
const PlotColour kFront = srgb(0.12f, 0.35f, 0.80f);
const PlotColour kFrontLine = srgb(0.45f, 0.62f, 0.92f);
const PlotColour kDefault = srgb(0.86f, 0.10f, 0.10f);
const PlotColour kReference = srgb(0.0f, 0.0f, 0.0f);

constexpr int kSmall = 1, kLarge = 2;  // text scales: ticks, legend, notes / title, axis labels
constexpr int kOtherRadius = 3, kFrontRadius = 5, kDefaultRadius = 9, kReferenceHalf = 4;

// ---- Primitives: clipped, coverage-blended in linear colour ----

void blend(Image& im, int x, int y, PlotColour c, float coverage) {
  if (x < 0 || y < 0 || x >= im.width || y >= im.height || !(coverage > 0.0f)) return;
  const float a = std::min(coverage, 1.0f);
  float* p = im.pixel(x, y);
  p[0] += (c.r - p[0]) * a;
  p[1] += (c.g - p[1]) * a;
  p[2] += (c.b - p[2]) * a;
}

// The pixel indices [lo, hi) whose centres can lie in [a, b], clipped to [0, n); safe for any
// double (huge or NaN gives an empty span).
bool pixelSpan(double a, double b, int n, int& lo, int& hi) {
  if (!(a <= b)) return false;
  lo = int(std::clamp(std::floor(a), 0.0, double(n)));
  hi = int(std::clamp(std::ceil(b), 0.0, double(n)));
  return lo < hi;
}

void fillRect(Image& im, int x, int y, int w, int h, PlotColour c) {
  for (int j = std::max(y, 0); j < std::min(y + h, im.height); ++j)
    for (int i = std::max(x, 0); i < std::min(x + w, im.width); ++i) blend(im, i, j, c, 1.0f);
}

// Pixels at distance d from the centre get coverage clamp(outer + 0.5 - d) (and d - inner + 0.5
// for a ring), a one-pixel antialiased edge.
void fillRing(Image& im, PlotPixel c, double outer, double inner, PlotColour colour) {
  int x0, x1, y0, y1;
  if (!pixelSpan(c.x - outer - 1, c.x + outer + 1, im.width, x0, x1) ||
      !pixelSpan(c.y - outer - 1, c.y + outer + 1, im.height, y0, y1))
    return;
  for (int j = y0; j < y1; ++j)
    for (int i = x0; i < x1; ++i) {
      const double d = std::hypot(i + 0.5 - c.x, j + 0.5 - c.y);
      blend(im, i, j, colour, float(std::min(outer + 0.5 - d, d - inner + 0.5)));
    }
}
void fillDisc(Image& im, PlotPixel c, double r, PlotColour colour) { fillRing(im, c, r, -1.0, colour); }

// A segment of width 2·halfWidth with round caps, by distance from each pixel centre.
void drawSegment(Image& im, PlotPixel a, PlotPixel b, double halfWidth, PlotColour colour) {
  int x0, x1, y0, y1;
  const double pad = halfWidth + 1;
  if (!pixelSpan(std::min(a.x, b.x) - pad, std::max(a.x, b.x) + pad, im.width, x0, x1) ||
      !pixelSpan(std::min(a.y, b.y) - pad, std::max(a.y, b.y) + pad, im.height, y0, y1))
    return;
  const double dx = b.x - a.x, dy = b.y - a.y, len2 = dx * dx + dy * dy;
  for (int j = y0; j < y1; ++j)
    for (int i = x0; i < x1; ++i) {
      const double px = i + 0.5 - a.x, py = j + 0.5 - a.y;
      const double t = len2 > 0 ? std::clamp((px * dx + py * dy) / len2, 0.0, 1.0) : 0.0;
      const double d = std::hypot(px - t * dx, py - t * dy);
      blend(im, i, j, colour, float(halfWidth + 0.5 - d));
    }
}

void fillSquare(Image& im, PlotPixel c, int half, PlotColour colour) {
  if (!std::isfinite(c.x) || !std::isfinite(c.y)) return;
  fillRect(im, int(std::floor(c.x)) - half, int(std::floor(c.y)) - half, 2 * half + 1, 2 * half + 1, colour);
}

// Text read bottom to top (the y axis label): (x, y) is the bottom-left corner.
void drawTextUp(Image& im, int x, int y, std::string_view text, int s, PlotColour colour) {
  for (size_t k = 0; k < text.size(); ++k) {
    const unsigned char ch = text[k];
    const uint8_t* g = kGlyphs[(ch < 32 || ch > 126) ? '?' - 32 : ch - 32];
    const int base = y - int(k) * kPlotGlyphAdvance * s;
    for (int row = 0; row < kPlotGlyphHeight; ++row)
      for (int col = 0; col < 5; ++col)
        if (g[row] & (0x10 >> col)) fillRect(im, x + row * s, base - (col + 1) * s, s, s, colour);
  }
}

// ---- Ticks ----

struct Tick {
  double at;          // axis units
  std::string label;  // empty: a minor tick, unlabelled and without a grid line
};

std::string formatValue(double v, double step) {
  if (std::fabs(v) < step * 1e-6) v = 0.0;  // no "-0"
  char buf[32];
  const double mag = std::max(std::fabs(v), step);
  if (mag >= 1e6 || step < 1e-4) {
    std::snprintf(buf, sizeof buf, "%.3g", v);
  } else {
    const int decimals = std::max(0, int(-std::floor(std::log10(step) + 1e-9)));
    std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  }
  return buf;
}

// Multiples of a 1/2/5 step in [lo, hi], about `target` of them.
std::vector<double> niceValues(double lo, double hi, int target, double& step) {
  std::vector<double> out;
  const double span = hi - lo;
  if (!(span > 0) || !std::isfinite(span)) return out;
  const double raw = span / target, mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double norm = raw / mag;
  step = (norm < 1.5 ? 1 : norm < 3.5 ? 2 : norm < 7.5 ? 5 : 10) * mag;
  for (double k = std::ceil(lo / step); k * step <= hi + step * 1e-9 && out.size() < 64; k += 1)
    out.push_back(k * step);
  return out;
}

std::vector<Tick> linearTicks(double lo, double hi, int target) {
  std::vector<Tick> ticks;
  double step = 1;
  for (double v : niceValues(lo, hi, target, step)) ticks.push_back({v, formatValue(v, step)});
  return ticks;
}

std::string formatPower(int mantissa, int decade) {
  char buf[32];
  if (decade >= -4 && decade <= 5)
    std::snprintf(buf, sizeof buf, "%g", mantissa * std::pow(10.0, decade));
  else
    std::snprintf(buf, sizeof buf, "%de%d", mantissa, decade);
  return buf;
}

// Log axis (lo, hi in decades): labelled decades; with fewer than four, also 2 and 5; within
// about one decade, plain 1/2/5 steps of the values. Unlabelled minor ticks at 2..9 × 10^d.
std::vector<Tick> logTicks(double lo, double hi) {
  const int d0 = int(std::floor(lo)), d1 = int(std::ceil(hi));
  const int every = std::max(1, (d1 - d0 + 7) / 8);  // at most ~8 labelled decades
  for (const std::vector<int>& mantissas : {std::vector<int>{1}, std::vector<int>{1, 2, 5}}) {
    std::vector<Tick> ticks;
    for (int d = d0; d <= d1; ++d)
      for (int m = 1; m <= 9; ++m) {
        const double at = d + std::log10(double(m));
        if (at < lo - 1e-9 || at > hi + 1e-9) continue;
        const bool labelled = std::find(mantissas.begin(), mantissas.end(), m) != mantissas.end() &&
                              (m != 1 || (d - d0) % every == 0);
        if (labelled) ticks.push_back({at, formatPower(m, d)});
        else if (d1 - d0 <= 8) ticks.push_back({at, ""});
      }
    const auto labelled = std::count_if(ticks.begin(), ticks.end(), [](const Tick& t) { return !t.label.empty(); });
    if (labelled >= 4) return ticks;
  }
  std::vector<Tick> ticks;
  double step = 1;
  for (double v : niceValues(std::pow(10.0, lo), std::pow(10.0, hi), 5, step))
    if (v > 0) ticks.push_back({std::log10(v), formatValue(v, step)});
  return ticks;
}

// ---- Layout ----

struct Layout {
  PlotAxes axes;
  std::vector<Tick> xTicks, yTicks;
  PixelRect legend;
};

// Axis range of the values (already in axis units), padded so markers clear the box.
void axisRange(double lo, double hi, bool log, double& outLo, double& outHi) {
  if (!(lo <= hi) || !std::isfinite(hi - lo)) {  // no values, or a span a double cannot hold
    lo = 0.0;  // 1 .. 100 on a log axis, 0 .. 1 on a linear one
    hi = log ? 2.0 : 1.0;
  } else if (hi - lo < 1e-12 * std::max(1.0, std::fabs(lo))) {  // one value: centre it
    const double half = log ? 0.5 : std::max(std::fabs(lo) * 0.1, 0.5);
    lo -= half;
    hi += half;
  }
  const double pad = (hi - lo) * 0.06;
  outLo = lo - pad;
  outHi = hi + pad;
}

std::string countNote(int n, const char* what) {
  return std::to_string(n) + (n == 1 ? " setting " : " settings ") + what;
}

const char* const kLegendNames[] = {"pareto front", "other settings", "default", "reference"};
constexpr int kLegendRow = 16;

Layout layOut(const PlotSpec& spec) {
  Layout L;
  PlotAxes& A = L.axes;
  A.width = std::clamp(spec.width, 1, 8192);
  A.height = std::clamp(spec.height, 1, 8192);
  A.logX = spec.logX;
  A.logY = spec.logY;
  A.higherIsBetter = spec.higherIsBetter;

  // Which points can be placed, and the range of those that can.
  double xMin = INFINITY, xMax = -INFINITY, yMin = INFINITY, yMax = -INFINITY;
  int nan = 0, inf = 0, xNonPositive = 0, yNonPositive = 0, exact = 0, placed = 0;
  for (const PlotPoint& p : spec.points) {
    const bool isExact = p.y == INFINITY && spec.higherIsBetter;
    if (std::isnan(p.x) || std::isnan(p.y)) { ++nan; continue; }
    if (std::isinf(p.x) || (std::isinf(p.y) && !isExact)) { ++inf; continue; }
    if (spec.logX && p.x <= 0) { ++xNonPositive; continue; }
    if (spec.logY && !isExact && p.y <= 0) { ++yNonPositive; continue; }
    const double ax = spec.logX ? std::log10(p.x) : p.x;
    xMin = std::min(xMin, ax);
    xMax = std::max(xMax, ax);
    ++placed;
    if (isExact) { ++exact; continue; }
    const double ay = spec.logY ? std::log10(p.y) : p.y;
    yMin = std::min(yMin, ay);
    yMax = std::max(yMax, ay);
  }
  axisRange(xMin, xMax, spec.logX, A.xLo, A.xHi);
  axisRange(yMin, yMax, spec.logY, A.yLo, A.yHi);
  if (placed == 0) A.notes.push_back(spec.points.empty() ? "no settings to plot" : "no setting could be placed");
  if (nan + inf > 0)
    A.notes.push_back(countNote(nan + inf, nan == 0 ? "off the chart (inf)" : inf == 0 ? "off the chart (nan)"
                                                                                        : "off the chart (nan/inf)"));
  if (xNonPositive > 0) A.notes.push_back(countNote(xNonPositive, "not shown: x <= 0 on a log axis"));
  if (yNonPositive > 0) A.notes.push_back(countNote(yNonPositive, "not shown: y <= 0 on a log axis"));
  L.xTicks = spec.logX ? logTicks(A.xLo, A.xHi) : linearTicks(A.xLo, A.xHi, 7);
  L.yTicks = spec.logY ? logTicks(A.yLo, A.yHi) : linearTicks(A.yLo, A.yHi, 6);

  // Margins from what goes in them.
  int yTickWidth = exact > 0 ? textWidth("exact", kSmall) : 0;
  for (const Tick& t : L.yTicks) yTickWidth = std::max(yTickWidth, textWidth(t.label, kSmall));
  int legendText = textWidth("higher is better", kSmall);
  for (const char* name : kLegendNames) legendText = std::max(legendText, textWidth(name, kSmall));
  const int legendWidth = 34 + legendText;
  const int noteHeight = int(A.notes.size()) * 12;
  const int left = 10 + kPlotGlyphHeight * kLarge + 12 + yTickWidth + 10;
  const int right = legendWidth + 24;
  const int top = 14 + kPlotGlyphHeight * kLarge + 14;
  const int bottom = 8 + kPlotGlyphHeight * kSmall + 10 + kPlotGlyphHeight * kLarge + 10 + noteHeight + 4;
  A.area = {left, top, std::max(1, A.width - left - right), std::max(1, A.height - top - bottom)};
  L.legend = {A.area.x + A.area.width + 16, A.area.y, legendWidth, 5 * kLegendRow + 10};
  if (noteHeight > 0) A.noteArea = {8, A.height - 4 - noteHeight, std::max(0, A.width - 16), noteHeight};
  if (exact > 0) A.exactRow = A.area.y + std::min(28, A.area.height / 4) / 2;
  return L;
}

}  // namespace

std::optional<PlotPixel> PlotAxes::toPixel(double x, double y) const {
  if (!std::isfinite(x) || std::isnan(y) || y == -INFINITY || (logX && x <= 0)) return std::nullopt;
  const bool exact = y == INFINITY;
  if ((exact && exactRow < 0) || (!exact && logY && y <= 0)) return std::nullopt;
  // The finite values sit below the exact row's band when there is one.
  const double band = exactRow >= 0 ? 2.0 * (exactRow - area.y) : 0.0;
  const double ax = logX ? std::log10(x) : x;
  const double px = area.x + (ax - xLo) / (xHi - xLo) * area.width;
  double py = exactRow + 0.5;
  if (!exact) {
    const double ay = logY ? std::log10(y) : y;
    py = area.y + area.height - (ay - yLo) / (yHi - yLo) * (area.height - band);
  }
  // Bounded so that callers can convert to int; placed points lie well inside anyway.
  return PlotPixel{std::clamp(px, -1e6, 1e6), std::clamp(py, -1e6, 1e6)};
}

PlotAxes plotAxes(const PlotSpec& spec) { return layOut(spec).axes; }

int textWidth(std::string_view text, int scale) {
  return int(text.size()) * kPlotGlyphAdvance * std::max(scale, 1);
}

void drawText(Image& image, int x, int y, std::string_view text, int scale, PlotColour colour) {
  const int s = std::max(scale, 1);
  for (size_t k = 0; k < text.size(); ++k) {
    const unsigned char ch = text[k];
    const uint8_t* g = kGlyphs[(ch < 32 || ch > 126) ? '?' - 32 : ch - 32];
    const int cx = x + int(k) * kPlotGlyphAdvance * s;
    for (int row = 0; row < kPlotGlyphHeight; ++row)
      for (int col = 0; col < 5; ++col)
        if (g[row] & (0x10 >> col)) fillRect(image, cx + col * s, y + row * s, s, s, colour);
  }
}

Image renderPlot(const PlotSpec& spec) {
  const Layout L = layOut(spec);
  const PlotAxes& A = L.axes;
  const PixelRect& r = A.area;
  Image im(A.width, A.height);
  for (size_t i = 0; i < im.pixelCount(); ++i) {
    float* p = &im.rgba[i * 4];
    p[0] = kWhite.r, p[1] = kWhite.g, p[2] = kWhite.b, p[3] = 1.0f;
  }
  const auto xPixel = [&](double at) { return r.x + int(std::floor((at - A.xLo) / (A.xHi - A.xLo) * r.width)); };
  const auto yPixel = [&](double at) {
    const int band = A.exactRow >= 0 ? 2 * (A.exactRow - r.y) : 0;
    return r.y + r.height - int(std::ceil((at - A.yLo) / (A.yHi - A.yLo) * (r.height - band)));
  };

  // Grid, ticks and tick labels; x labels that would overlap the previous one are left out.
  int lastLabelEnd = -1000000;
  for (const Tick& t : L.xTicks) {
    const int px = xPixel(t.at);
    if (!t.label.empty()) fillRect(im, px, r.y, 1, r.height, kGrid);
    fillRect(im, px, r.y + r.height, 1, t.label.empty() ? 3 : 5, kInk);
    const int w = textWidth(t.label, kSmall), lx = px - w / 2;
    if (t.label.empty() || lx < lastLabelEnd + 8) continue;
    drawText(im, lx, r.y + r.height + 8, t.label, kSmall, kInk);
    lastLabelEnd = lx + w;
  }
  for (const Tick& t : L.yTicks) {
    const int py = yPixel(t.at);
    if (!t.label.empty()) fillRect(im, r.x, py, r.width, 1, kGrid);
    fillRect(im, r.x - (t.label.empty() ? 3 : 5), py, t.label.empty() ? 3 : 5, 1, kInk);
    drawText(im, r.x - 8 - textWidth(t.label, kSmall), py - 3, t.label, kSmall, kInk);
  }
  if (A.exactRow >= 0) {
    fillRect(im, r.x, A.exactRow, r.width, 1, kGrid);
    fillRect(im, r.x - 5, A.exactRow, 5, 1, kInk);
    drawText(im, r.x - 8 - textWidth("exact", kSmall), A.exactRow - 3, "exact", kSmall, kInk);
  }

  // Points: every one grey, then the front over them, then the reference and the defaults on top.
  std::vector<PlotPixel> front;
  std::vector<std::pair<PlotPixel, std::string>> defaults;
  std::vector<std::pair<double, PlotPixel>> frontByX;
  for (const PlotPoint& p : spec.points) {
    const std::optional<PlotPixel> at = A.toPixel(p.x, p.y);
    if (!at) continue;
    fillDisc(im, *at, kOtherRadius, kOther);
    if (p.onFront) frontByX.push_back({p.x, *at});
    if (p.isDefault) defaults.push_back({*at, p.label.empty() ? "default" : p.label});
  }
  std::stable_sort(frontByX.begin(), frontByX.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  for (size_t i = 1; i < frontByX.size(); ++i) drawSegment(im, frontByX[i - 1].second, frontByX[i].second, 1.0, kFrontLine);
  for (const auto& f : frontByX) fillDisc(im, f.second, kFrontRadius, kFront);
  for (const PlotPoint& p : spec.points)
    if (p.isReference)
      if (const auto at = A.toPixel(p.x, p.y)) fillSquare(im, *at, kReferenceHalf, kReference);
  for (const auto& [at, label] : defaults) {
    fillRing(im, at, kDefaultRadius, kDefaultRadius - 2.2, kDefault);
    const int w = textWidth(label, kSmall);
    int lx = int(at.x) + kDefaultRadius + 4;
    if (lx + w > r.x + r.width) lx = int(at.x) - kDefaultRadius - 4 - w;
    drawText(im, lx, std::clamp(int(at.y) - 3, r.y + 2, r.y + r.height - 10), label, kSmall, kDefault);
  }

  // Axes box, labels, title.
  fillRect(im, r.x - 1, r.y - 1, r.width + 2, 1, kInk);
  fillRect(im, r.x - 1, r.y + r.height, r.width + 2, 1, kInk);
  fillRect(im, r.x - 1, r.y - 1, 1, r.height + 2, kInk);
  fillRect(im, r.x + r.width, r.y - 1, 1, r.height + 2, kInk);
  const int xLabelY = r.y + r.height + 8 + kPlotGlyphHeight * kSmall + 10;
  drawText(im, r.x + (r.width - textWidth(spec.xLabel, kLarge)) / 2, xLabelY, spec.xLabel, kLarge, kInk);
  drawTextUp(im, 10, r.y + (r.height + textWidth(spec.yLabel, kLarge)) / 2, spec.yLabel, kLarge, kInk);
  drawText(im, r.x + (r.width - textWidth(spec.title, kLarge)) / 2, 14, spec.title, kLarge, kInk);

  // Legend: one sample marker per kind, then which way is better.
  const PixelRect& g = L.legend;
  fillRect(im, g.x, g.y, g.width, 1, kMuted);
  fillRect(im, g.x, g.y + g.height - 1, g.width, 1, kMuted);
  fillRect(im, g.x, g.y, 1, g.height, kMuted);
  fillRect(im, g.x + g.width - 1, g.y, 1, g.height, kMuted);
  for (int k = 0; k < 5; ++k) {
    const PlotPixel m{g.x + 14.0, g.y + 6.0 + k * kLegendRow + 7.5};
    if (k == 0) {
      drawSegment(im, {m.x - 9, m.y}, {m.x + 9, m.y}, 1.0, kFrontLine);
      fillDisc(im, m, kFrontRadius, kFront);
    }
    if (k == 1) fillDisc(im, m, kOtherRadius, kOther);
    if (k == 2) fillRing(im, m, kDefaultRadius - 2, kDefaultRadius - 4.2, kDefault);
    if (k == 3) fillSquare(im, m, kReferenceHalf, kReference);
    const std::string text = k < 4 ? kLegendNames[k] : spec.higherIsBetter ? "higher is better" : "lower is better";
    drawText(im, g.x + (k < 4 ? 28 : 8), int(m.y) - 3, text, kSmall, k < 4 ? kInk : kMuted);
  }

  for (size_t k = 0; k < A.notes.size(); ++k)
    drawText(im, A.noteArea.x, A.noteArea.y + int(k) * 12 + 2, A.notes[k], kSmall, kMuted);
  return im;
}

}  // namespace brickray::study
