// Transfer functions: validation errors name the field, piecewise-linear evaluation, the
// O(1) max-opacity bound (never below the truth, zero on transparent ranges), built-in colour
// maps and ParaView presets.
#include "common/transfer_function.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "common/image.h"

namespace {

using brickray::TfColorPoint;
using brickray::TfOpacityPoint;
using brickray::TransferFunction;
using brickray::Vec3f;

void expectError(const brickray::Result<TransferFunction>& r, const std::string& needle) {
  ASSERT_FALSE(r.ok()) << "expected an error containing '" << needle << "'";
  EXPECT_NE(r.error().message.find(needle), std::string::npos) << r.error().message;
}

TEST(TransferFunction, EvaluatesPiecewiseLinearAndClampsOutside) {
  auto tf = TransferFunction::create({{0, {0, 0, 0}}, {10, {1, 0.5f, 0}}, {20, {1, 1, 1}}},
                                     {{5, 0}, {15, 1}}, "transferFunction");
  ASSERT_TRUE(tf.ok()) << tf.error().toString();
  EXPECT_EQ(tf->color(-3).x, 0.0f);
  EXPECT_FLOAT_EQ(tf->color(5).x, 0.5f);
  EXPECT_FLOAT_EQ(tf->color(5).y, 0.25f);
  EXPECT_FLOAT_EQ(tf->color(15).z, 0.5f);
  EXPECT_EQ(tf->color(99).y, 1.0f);
  EXPECT_EQ(tf->opacity(0), 0.0f);
  EXPECT_FLOAT_EQ(tf->opacity(10), 0.5f);
  EXPECT_EQ(tf->opacity(100), 1.0f);
}

TEST(TransferFunction, EqualValuesMakeAStep) {
  auto tf = TransferFunction::create({{0, {1, 1, 1}}}, {{0, 0}, {10, 0}, {10, 1}, {20, 1}}, "tf");
  ASSERT_TRUE(tf.ok());
  EXPECT_EQ(tf->opacity(9.999), 0.0f);
  EXPECT_EQ(tf->opacity(10), 1.0f);
  EXPECT_EQ(tf->opacity(10.001), 1.0f);
}

TEST(TransferFunction, BadPointsAreErrorsNamingTheField) {
  expectError(TransferFunction::create({}, {{0, 1}}, "transferFunction"), "transferFunction.colors");
  expectError(TransferFunction::create({{0, {1, 1, 1}}}, {}, "transferFunction"), "transferFunction.opacity");
  expectError(TransferFunction::create({{0, {1, 1, 1}}}, {{0, 0}, {5, 1}, {3, 1}}, "transferFunction"),
              "transferFunction.opacity[2]: values must not decrease");
  expectError(TransferFunction::create({{2, {1, 1, 1}}, {1, {0, 0, 0}}}, {{0, 1}}, "tf"), "tf.colors[1]");
  expectError(TransferFunction::create({{0, {1, 1.5f, 1}}}, {{0, 1}}, "tf"), "tf.colors[0]: r, g, b must be in [0, 1]");
  expectError(TransferFunction::create({{0, {1, 1, 1}}}, {{0, -0.1f}}, "tf"), "tf.opacity[0]: alpha must be in [0, 1]");
  expectError(TransferFunction::create({{std::nan(""), {1, 1, 1}}}, {{0, 1}}, "tf"), "tf.colors[0]: value must be finite");
  expectError(TransferFunction::create({{0, {1, 1, 1}}}, {{std::numeric_limits<double>::infinity(), 1}}, "tf"),
              "tf.opacity[0]: value must be finite");
  expectError(TransferFunction::create({{0, {1, 1, std::nan("")}}}, {{0, 1}}, "tf"), "tf.colors[0]");
}

TEST(TransferFunction, MaxOpacityNeverBelowTheTruthAndZeroWhereTransparent) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int trial = 0; trial < 40; ++trial) {
    // Random opacity points over [0, 1000] with transparent stretches.
    std::vector<TfOpacityPoint> op;
    double v = u(rng) * 50;
    for (int i = 0; i < 8; ++i) {
      op.push_back({v, u(rng) < 0.4 ? 0.0f : float(u(rng))});
      v += u(rng) * 150;
    }
    auto tf = TransferFunction::create({{0, {1, 1, 1}}}, op, "tf");
    ASSERT_TRUE(tf.ok());
    for (int q = 0; q < 300; ++q) {
      double a = u(rng) * 1100 - 50, b = a + u(rng) * (q % 3 == 0 ? 2.0 : 200.0);
      float truth = std::max(tf->opacity(a), tf->opacity(b));
      for (const auto& p : op)
        if (p.value > a && p.value < b) truth = std::max(truth, p.alpha);
      for (int s = 0; s <= 64; ++s) truth = std::max(truth, tf->opacity(a + (b - a) * s / 64.0));
      ASSERT_GE(tf->maxOpacity(a, b), truth) << "trial " << trial << " [" << a << ", " << b << "]";
    }
  }
  // A wide transparent stretch reports exactly zero away from its ends; a tiny opacity just
  // past the end is not lost.
  auto tf = TransferFunction::create({{0, {1, 1, 1}}}, {{0, 0}, {500, 0}, {501, 0.5f}, {1000, 0.5f}}, "tf");
  ASSERT_TRUE(tf.ok());
  EXPECT_EQ(tf->maxOpacity(10, 400), 0.0f);
  EXPECT_GT(tf->maxOpacity(10, 500.0001), 0.0f);
  EXPECT_GE(tf->maxOpacity(600, 601), 0.5f);
}

TEST(TransferFunction, BuiltinColormapsSpanTheRangeInLinearRgb) {
  for (const std::string& name : TransferFunction::builtinColormapNames()) {
    auto pts = TransferFunction::builtinColormap(name, -10, 30, "transferFunction.colormap");
    ASSERT_TRUE(pts.ok()) << name;
    EXPECT_EQ(pts->front().value, -10);
    EXPECT_EQ(pts->back().value, 30);
    EXPECT_TRUE(TransferFunction::create(*pts, {{0, 1}}, "tf").ok()) << name;
  }
  auto viridis = TransferFunction::builtinColormap("viridis", 0, 1, "c");
  ASSERT_TRUE(viridis.ok());
  // matplotlib's viridis(0) is sRGB (0.267004, 0.004874, 0.329415).
  EXPECT_NEAR(viridis->front().rgb.x, brickray::srgbToLinear(0.267004f), 1e-6);
  auto bad = TransferFunction::builtinColormap("jet", 0, 1, "transferFunction.colormap");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("transferFunction.colormap: unknown colour map 'jet'"), std::string::npos);
  EXPECT_FALSE(TransferFunction::builtinColormap("viridis", 1, 0, "c").ok());
}

TEST(TransferFunction, ReadsParaViewPresets) {
  const std::string json = R"([
    {"Name": "Other", "RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1]},
    {"Name": "Bone", "ColorSpace": "RGB",
     "RGBPoints": [10, 0, 0, 0, 20, 1, 0.5, 0.25],
     "Points": [10, 0, 0.5, 0, 15, 0.2, 0.5, 0, 20, 0.9, 0.5, 0]}])";
  auto tf = TransferFunction::fromParaViewPreset(json, "Bone", "bone.json");
  ASSERT_TRUE(tf.ok()) << tf.error().toString();
  ASSERT_EQ(tf->colorPoints().size(), 2u);
  EXPECT_FLOAT_EQ(tf->colorPoints()[1].rgb.y, brickray::srgbToLinear(0.5f));  // sRGB in, linear held
  EXPECT_FLOAT_EQ(tf->opacity(15), 0.2f);
  EXPECT_FLOAT_EQ(tf->opacity(17.5), 0.55f);
  auto first = TransferFunction::fromParaViewPreset(json, "", "bone.json");
  ASSERT_TRUE(first.ok());
  EXPECT_EQ(first->opacity(0.5), 1.0f);  // no Points: opaque
}

TEST(TransferFunction, BadParaViewPresetsAreErrorsNamingFileAndField) {
  expectError(TransferFunction::fromParaViewPreset("[1, 2", "", "p.json"), "p.json: not valid JSON");
  expectError(TransferFunction::fromParaViewPreset(R"([{"Name": "A", "RGBPoints": [0, 0, 0, 0]}])", "B", "p.json"),
              "no preset named 'B'");
  expectError(TransferFunction::fromParaViewPreset(R"({"Name": "A"})", "", "p.json"), "has no RGBPoints");
  expectError(TransferFunction::fromParaViewPreset(R"({"RGBPoints": [0, 0, 0]})", "", "p.json"),
              "RGBPoints must hold groups of 4");
  expectError(TransferFunction::fromParaViewPreset(R"({"RGBPoints": [0, 0, 2, 0]})", "", "p.json"), "RGBPoints[2]");
  expectError(TransferFunction::fromParaViewPreset(R"({"RGBPoints": [0, 0, 0, 0], "Points": [0, 1, 0.3, 0]})", "",
                                                   "p.json"),
              "midpoint 0.3");
  expectError(TransferFunction::fromParaViewPreset(R"({"RGBPoints": [0, 0, "x", 0]})", "", "p.json"),
              "RGBPoints[2] is not a number");
  expectError(TransferFunction::fromParaViewPreset(R"({"RGBPoints": [1, 0, 0, 0, 0, 1, 1, 1]})", "", "p.json"),
              "values must not decrease");
}

}  // namespace
