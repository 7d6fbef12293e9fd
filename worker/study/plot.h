// A dependency-free scatter-plot rasteriser: `brickray study` draws one Pareto-front image per
// error metric with it (x = ms per frame, y = the metric), so the study needs no plotting
// library. Output is a brickray::Image the caller encodes (PNG) as it does renders.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "common/image.h"

namespace brickray::study {

// One measured setting.
struct PlotPoint {
  double x = 0.0;  // ms per frame
  double y = 0.0;  // the metric; +inf (psnr of an exact match) goes to the "exact" row, see PlotAxes
  bool onFront = false;      // on the Pareto front: big blue marker, joined to the others in x order
  bool isDefault = false;    // the default settings: red ring with `label` ("default" when empty)
  bool isReference = false;  // the reference render: black square
  std::string label;         // drawn for default points only
};

struct PlotSpec {
  std::string title;   // e.g. "dvr on embryo: psnr vs time"
  std::string xLabel;  // e.g. "ms per frame (median)"
  std::string yLabel;  // e.g. "psnr (dB)"
  bool logX = true;
  bool logY = false;
  // psnr: true. Says which way the legend points, and whether y = +inf means "exact" (drawn in a
  // row above the finite values) or a failure (skipped and counted in a note).
  bool higherIsBetter = false;
  std::vector<PlotPoint> points;
  int width = 800, height = 560;  // pixels, each clamped to [1, 8192]
};

// Continuous pixel coordinates, x right and y down; pixel (i, j) covers [i, i+1) x [j, j+1).
struct PlotPixel {
  double x = 0.0, y = 0.0;
};

// Where renderPlot puts things: tests and callers compute marker positions from it.
struct PlotAxes {
  int width = 0, height = 0;  // of the image
  PixelRect area;             // inside the axes box; every placed point lies in it
  bool logX = true, logY = false;
  bool higherIsBetter = false;
  // Axis range in axis units: the value, or log10 of it on a log axis. Never empty.
  double xLo = 0.0, xHi = 1.0, yLo = 0.0, yHi = 1.0;
  int exactRow = -1;  // pixel row of y = +inf points when higherIsBetter and any exist, else -1
  // Why some points are missing or the plot is empty, one line each, written in noteArea
  // (empty rect when there are no notes).
  std::vector<std::string> notes;
  PixelRect noteArea;

  // Where (x, y) is drawn; nullopt when it is not: NaN, ±inf x, -inf y, +inf y without an exact
  // row, or a value ≤ 0 on a log axis.
  std::optional<PlotPixel> toPixel(double x, double y) const;
};

PlotAxes plotAxes(const PlotSpec& spec);

// The plot as linear RGBA, opaque: white background, grid, ticks, labels, points, front line,
// legend and notes. Never fails; degenerate input (no points, one point, equal values, NaN)
// gives a plot with default ranges and a note.
Image renderPlot(const PlotSpec& spec);

// Built-in bitmap text (5x8 glyphs in a 6-pixel advance, ASCII 32..126, others drawn as '?'),
// scaled by an integer `scale` ≥ 1. (x, y) is the top-left of the first cell; clipped to the
// image. Colour is linear RGB.
struct PlotColour {
  float r = 0.0f, g = 0.0f, b = 0.0f;
};
constexpr int kPlotGlyphAdvance = 6, kPlotGlyphHeight = 8;  // at scale 1
int textWidth(std::string_view text, int scale);            // advance × length × scale
void drawText(Image& image, int x, int y, std::string_view text, int scale, PlotColour colour);

}  // namespace brickray::study
