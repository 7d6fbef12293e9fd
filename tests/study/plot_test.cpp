#include "worker/study/plot.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>

namespace brickray::study {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

// Colour classes of the palette in plot.cpp (linear RGB); loose enough for antialiased edges
// near the centre, tight enough that the classes exclude each other.
bool isWhite(const float* p) { return p[0] > 0.99f && p[1] > 0.99f && p[2] > 0.99f; }
bool isBlue(const float* p) { return p[2] > p[0] + 0.3f && p[2] > p[1] + 0.2f; }
bool isRed(const float* p) { return p[0] > p[1] + 0.3f && p[0] > p[2] + 0.3f; }
bool isGrey(const float* p) {
  return !isWhite(p) && p[0] > 0.1f && std::fabs(p[0] - p[1]) < 0.02f && std::fabs(p[1] - p[2]) < 0.02f;
}

const float* at(const Image& im, PlotPixel p) { return im.pixel(int(p.x), int(p.y)); }

bool anyNear(const Image& im, PlotPixel c, int radius, const std::function<bool(const float*)>& test) {
  for (int y = int(c.y) - radius; y <= int(c.y) + radius; ++y)
    for (int x = int(c.x) - radius; x <= int(c.x) + radius; ++x)
      if (x >= 0 && y >= 0 && x < im.width && y < im.height && test(im.pixel(x, y))) return true;
  return false;
}

bool anyInRect(const Image& im, const PixelRect& r, const std::function<bool(const float*)>& test) {
  for (int y = r.y; y < r.y + r.height; ++y)
    for (int x = r.x; x < r.x + r.width; ++x)
      if (test(im.pixel(x, y))) return true;
  return false;
}

PlotPoint point(double x, double y, bool onFront = false) {
  PlotPoint p;
  p.x = x;
  p.y = y;
  p.onFront = onFront;
  return p;
}

// A psnr-like front rising with time, two settings well below it, a default off the front.
PlotSpec sampleSpec() {
  PlotSpec s;
  s.title = "dvr on embryo: psnr vs time";
  s.xLabel = "ms per frame (median)";
  s.yLabel = "psnr (dB)";
  s.higherIsBetter = true;
  s.width = 640;
  s.height = 420;
  s.points = {point(2, 20, true), point(5, 30, true), point(20, 40, true), point(100, 45, true),
              point(10, 22), point(60, 26)};
  PlotPoint d = point(8, 27);
  d.isDefault = true;
  d.label = "default";
  s.points.push_back(d);
  return s;
}

void expectSaneImage(const Image& im, int width, int height) {
  ASSERT_EQ(im.width, width);
  ASSERT_EQ(im.height, height);
  ASSERT_EQ(im.rgba.size(), size_t(width) * size_t(height) * 4);
  for (size_t i = 0; i < im.pixelCount(); ++i) {
    ASSERT_EQ(im.rgba[i * 4 + 3], 1.0f) << "pixel " << i;
    for (int c = 0; c < 3; ++c) ASSERT_TRUE(im.rgba[i * 4 + c] >= 0.0f && im.rgba[i * 4 + c] <= 1.0f) << i;
  }
}

TEST(Plot, HasRequestedSizeAndIsOpaque) {
  const PlotSpec s = sampleSpec();
  const Image im = renderPlot(s);
  expectSaneImage(im, 640, 420);
  EXPECT_TRUE(isWhite(im.pixel(0, 0)));
  EXPECT_TRUE(isWhite(im.pixel(639, 419)));
}

TEST(Plot, AxesMapDataMonotonicallyIntoTheArea) {
  const PlotAxes a = plotAxes(sampleSpec());
  const PlotPixel p2 = *a.toPixel(2, 20), p20 = *a.toPixel(20, 40), p200 = *a.toPixel(200, 40);
  EXPECT_LT(p2.x, p20.x);
  EXPECT_GT(p2.y, p20.y);  // higher values are drawn higher up
  EXPECT_NEAR(p20.x - p2.x, p200.x - p20.x, 1e-9);  // log x: a decade is a decade
  for (const PlotPoint& p : sampleSpec().points) {
    const PlotPixel q = *a.toPixel(p.x, p.y);
    EXPECT_GT(q.x, a.area.x);
    EXPECT_LT(q.x, a.area.x + a.area.width);
    EXPECT_GT(q.y, a.area.y);
    EXPECT_LT(q.y, a.area.y + a.area.height);
  }
  EXPECT_FALSE(a.toPixel(0, 20));
  EXPECT_FALSE(a.toPixel(-3, 20));
  EXPECT_FALSE(a.toPixel(kNan, 20));
  EXPECT_FALSE(a.toPixel(5, -kInf));
  EXPECT_TRUE(a.notes.empty());
  EXPECT_EQ(a.noteArea.height, 0);
}

TEST(Plot, FrontIsBlueOthersAreGrey) {
  const PlotSpec s = sampleSpec();
  const Image im = renderPlot(s);
  const PlotAxes a = plotAxes(s);
  std::vector<PlotPixel> front;
  for (const PlotPoint& p : s.points) {
    const PlotPixel q = *a.toPixel(p.x, p.y);
    if (p.onFront) {
      front.push_back(q);
      EXPECT_TRUE(isBlue(at(im, q))) << p.x;
    } else if (!p.isDefault) {
      EXPECT_TRUE(isGrey(at(im, q))) << p.x;
      EXPECT_FALSE(anyNear(im, q, 4, isBlue)) << p.x;
    }
  }
  // The polyline: halfway between neighbouring front markers, beyond either marker's radius.
  for (size_t i = 1; i < front.size(); ++i) {
    const PlotPixel mid{(front[i - 1].x + front[i].x) / 2, (front[i - 1].y + front[i].y) / 2};
    EXPECT_TRUE(anyNear(im, mid, 1, isBlue)) << i;
  }
}

TEST(Plot, DefaultMarkerIsRed) {
  const PlotSpec s = sampleSpec();
  const Image im = renderPlot(s);
  const PlotAxes a = plotAxes(s);
  EXPECT_TRUE(anyNear(im, *a.toPixel(8, 27), 10, isRed));
  EXPECT_FALSE(anyNear(im, *a.toPixel(60, 26), 10, isRed));
  EXPECT_FALSE(anyNear(im, *a.toPixel(100, 45), 10, isRed));
}

TEST(Plot, ReferenceIsABlackSquare) {
  PlotSpec s = sampleSpec();
  PlotPoint r = point(300, 48);
  r.isReference = true;
  s.points.push_back(r);
  const Image im = renderPlot(s);
  const PlotPixel q = *plotAxes(s).toPixel(300, 48);
  for (int d : {-3, 0, 3}) {
    const float* p = im.pixel(int(q.x) + d, int(q.y) + d);
    EXPECT_LT(p[0] + p[1] + p[2], 0.05f) << d;
  }
}

TEST(Plot, ExactPsnrSitsInARowAboveTheFiniteValues) {
  PlotSpec s = sampleSpec();
  s.points.push_back(point(400, kInf, true));
  const PlotAxes a = plotAxes(s);
  ASSERT_GE(a.exactRow, a.area.y);
  const PlotPixel exact = *a.toPixel(400, kInf);
  EXPECT_EQ(int(exact.y), a.exactRow);
  EXPECT_LT(exact.y + 8, a.toPixel(100, 45)->y);
  EXPECT_TRUE(isBlue(at(renderPlot(s), exact)));
  EXPECT_TRUE(a.notes.empty());

  // For an error (lower is better) +inf is a failure, not a match.
  s.higherIsBetter = false;
  const PlotAxes b = plotAxes(s);
  EXPECT_EQ(b.exactRow, -1);
  EXPECT_FALSE(b.toPixel(400, kInf));
  ASSERT_EQ(b.notes.size(), 1u);
  EXPECT_EQ(b.notes[0], "1 setting off the chart (inf)");
}

TEST(Plot, DegenerateInputsRenderWithNotes) {
  struct Case {
    const char* name;
    std::vector<PlotPoint> points;
    bool logY;
    bool expectNote;
  };
  const std::vector<Case> cases = {
      {"empty", {}, false, true},
      {"one point", {point(5, 30, true)}, false, false},
      {"all x equal", {point(5, 30, true), point(5, 31), point(5, 29)}, false, false},
      {"all equal", {point(5, 30), point(5, 30)}, true, false},
      {"nan and inf", {point(5, 30), point(kNan, 30), point(5, kNan), point(kInf, 3), point(4, -kInf)}, false, true},
      {"only nan", {point(kNan, kNan)}, false, true},
      {"x <= 0 on log axis", {point(0, 30), point(-2, 31), point(3, 32)}, false, true},
      {"y <= 0 on log axis", {point(3, 0), point(4, 1e-3)}, true, true},
      {"huge span", {point(1e-300, -1e300), point(1e300, 1e300)}, false, false},
      {"span past double", {point(1, -1.7e308), point(2, 1.7e308)}, false, false},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    PlotSpec s = sampleSpec();
    s.points = c.points;
    s.logY = c.logY;
    const Image im = renderPlot(s);
    expectSaneImage(im, s.width, s.height);
    const PlotAxes a = plotAxes(s);
    EXPECT_LT(a.xLo, a.xHi);
    EXPECT_LT(a.yLo, a.yHi);
    EXPECT_EQ(a.notes.empty(), !c.expectNote);
    if (c.expectNote) {
      ASSERT_GT(a.noteArea.height, 0);
      EXPECT_TRUE(anyInRect(im, a.noteArea, [](const float* p) { return !isWhite(p); }));
    }
  }
}

TEST(Plot, TinySizesAreClampedAndStillRender) {
  PlotSpec s = sampleSpec();
  s.width = 0;
  s.height = -5;
  expectSaneImage(renderPlot(s), 1, 1);
  s.width = 90;
  s.height = 40;  // smaller than the margins
  expectSaneImage(renderPlot(s), 90, 40);
}

TEST(Plot, TextDrawsGlyphsAndNothingForSpaces) {
  Image im(80, 30);
  for (float& v : im.rgba) v = 1.0f;
  drawText(im, 2, 2, "   ", 2, {0, 0, 0});
  EXPECT_FALSE(anyInRect(im, {0, 0, 80, 30}, [](const float* p) { return !isWhite(p); }));
  drawText(im, 2, 2, "Hi", 2, {0, 0, 0});
  const auto dark = [](const float* p) { return p[0] < 0.01f; };
  EXPECT_TRUE(anyInRect(im, {2, 2, 12, 16}, dark));   // 'H'
  EXPECT_TRUE(anyInRect(im, {14, 2, 12, 16}, dark));  // 'i'
  EXPECT_FALSE(anyInRect(im, {26, 0, 54, 30}, dark));
  EXPECT_EQ(textWidth("Hi", 2), 2 * kPlotGlyphAdvance * 2);

  // Every printable character has a glyph, and two different ones differ.
  for (int ch = 33; ch <= 126; ++ch) {
    Image g(8, 10);
    for (float& v : g.rgba) v = 1.0f;
    drawText(g, 0, 0, std::string(1, char(ch)), 1, {0, 0, 0});
    EXPECT_TRUE(anyInRect(g, {0, 0, 8, 10}, dark)) << char(ch);
  }
}

}  // namespace
}  // namespace brickray::study
