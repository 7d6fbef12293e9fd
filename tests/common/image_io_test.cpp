#include "common/image_io.h"

#include <OpenImageIO/imageio.h>
#include <gtest/gtest.h>
#include <algorithm>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "common/image.h"
#include "tests/support/test_support.h"

namespace brickray {
namespace {

const float kInf = std::numeric_limits<float>::infinity();

// A deterministic image with colour, partial alpha, finite depths and misses.
Image testImage(int w, int h) {
  Image img(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float* p = img.pixel(x, y);
      p[0] = float(x) / float(w - 1);
      p[1] = float(y) / float(h - 1);
      p[2] = 0.5f * float((x * 7 + y * 3) % 11) / 10.0f;
      p[3] = (x + y) % 3 == 0 ? 1.0f : 0.25f + 0.5f * float(x % 2);
      img.depthAt(x, y) = (x + y) % 4 == 0 ? kInf : 0.125f + float(x) * 3.5f + float(y) / 7.0f;
    }
  return img;
}

bool sameBits(float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0; }

TEST(SrgbTest, KnownValues) {
  EXPECT_EQ(linearToSrgb(0.0f), 0.0f);
  EXPECT_NEAR(linearToSrgb(1.0f), 1.0f, 1e-6f);
  EXPECT_NEAR(linearToSrgb(0.5f), 0.735357f, 1e-5f);
  EXPECT_NEAR(linearToSrgb(0.18f), 0.461356f, 1e-5f);
  EXPECT_NEAR(linearToSrgb(0.002f), 0.002f * 12.92f, 1e-7f);  // linear toe
  EXPECT_NEAR(srgbToLinear(0.5f), 0.214041f, 1e-5f);
  EXPECT_NEAR(srgbToLinear(0.04f), 0.04f / 12.92f, 1e-7f);
  EXPECT_NEAR(srgbToLinear(1.0f), 1.0f, 1e-6f);
}

TEST(SrgbTest, InverseOfEachOther) {
  for (int i = 0; i <= 1000; ++i) {
    const float v = float(i) / 1000.0f;
    EXPECT_NEAR(srgbToLinear(linearToSrgb(v)), v, 2e-6f) << v;
    EXPECT_NEAR(linearToSrgb(srgbToLinear(v)), v, 2e-6f) << v;
  }
}

// The 8-bit code from the threshold table is the direct formula's, for floats spread over
// [0, 1] (every 61st bit pattern, 17M values), for every float within 2048 ulps of each
// code step, and for the values outside [0, 1].
TEST(SrgbTest, EightBitCodesFromTheTableEqualTheFormula) {
  auto direct = [](float v) {
    v = v > 0.0f ? std::min(v, 1.0f) : 0.0f;
    return int(std::lround(linearToSrgb(v) * 255.0f));
  };
  auto fromBits = [](uint32_t b) {
    float v;
    std::memcpy(&v, &b, 4);
    return v;
  };
  int64_t wrong = 0;
  for (uint32_t b = 0; b <= 0x3f800000u; b += 61) wrong += int(linearToSrgb8(fromBits(b))) != direct(fromBits(b));
  for (int c = 1; c <= 255; ++c) {
    // The step to code c lies between the last float below it and the first at or above.
    uint32_t lo = 0, hi = 0x3f800000u;
    while (lo < hi) {
      const uint32_t mid = lo + (hi - lo) / 2;
      if (direct(fromBits(mid)) >= c) hi = mid; else lo = mid + 1;
    }
    for (int64_t d = -2048; d <= 2048; ++d) {
      const int64_t b = int64_t(lo) + d;
      if (b < 0 || b > 0x3f800000) continue;
      wrong += int(linearToSrgb8(fromBits(uint32_t(b)))) != direct(fromBits(uint32_t(b)));
    }
  }
  EXPECT_EQ(wrong, 0);
  for (float v : {-1.0f, -0.0f, 0.0f, 1.0f, 1.5f, std::numeric_limits<float>::infinity(),
                  -std::numeric_limits<float>::infinity()})
    EXPECT_EQ(int(linearToSrgb8(v)), direct(v)) << v;
  EXPECT_EQ(int(linearToSrgb8(std::numeric_limits<float>::quiet_NaN())), 0);
}

TEST(SrgbTest, Monotonic) {
  float prev = -1.0f;
  for (int i = 0; i <= 4096; ++i) {
    const float s = linearToSrgb(float(i) / 4096.0f);
    EXPECT_GT(s, prev);
    prev = s;
  }
}

TEST(ImageIoTest, ExrRoundTripIsBitExact) {
  const Image img = testImage(17, 9);
  const std::string path = test::tempDir() + "/out.exr";
  auto st = writeExr(img, path);
  ASSERT_TRUE(st.ok()) << st.error().toString();
  auto back = readImage(path);
  ASSERT_TRUE(back.ok()) << back.error().toString();
  ASSERT_EQ(back->width, img.width);
  ASSERT_EQ(back->height, img.height);
  for (size_t i = 0; i < img.rgba.size(); ++i) ASSERT_TRUE(sameBits(back->rgba[i], img.rgba[i])) << i;
  for (size_t i = 0; i < img.depth.size(); ++i) ASSERT_TRUE(sameBits(back->depth[i], img.depth[i])) << i;
  EXPECT_TRUE(std::isinf(back->depthAt(0, 0)) && back->depthAt(0, 0) > 0);
}

TEST(ImageIoTest, ExrHasFloatChannelsRGBAZ) {
  const std::string path = test::tempDir() + "/channels.exr";
  ASSERT_TRUE(writeExr(testImage(4, 3), path).ok());
  auto in = OIIO::ImageInput::open(path);
  ASSERT_TRUE(in) << OIIO::geterror();
  const OIIO::ImageSpec& spec = in->spec();
  ASSERT_EQ(spec.nchannels, 5);
  const std::vector<std::string> expected = {"R", "G", "B", "A", "Z"};
  for (int c = 0; c < 5; ++c) {
    EXPECT_EQ(spec.channel_name(c), expected[size_t(c)]);
    EXPECT_EQ(spec.channelformat(c), OIIO::TypeDesc::FLOAT) << c;
  }
  EXPECT_EQ(spec.z_channel, 4);
  in->close();
}

// mip/minip/xray images carry their raw scalar result in a sixth float channel "value" (NaN
// where no sample was taken), read back bit for bit; a value channel of the wrong size is an
// error naming the file.
TEST(ImageIoTest, ExrValueChannelRoundTrip) {
  Image img = testImage(5, 4);
  img.value.resize(img.pixelCount());
  for (size_t i = 0; i < img.value.size(); ++i) img.value[i] = i % 5 == 0 ? std::nanf("") : 0.5f * float(i) - 3.25f;
  const std::string path = test::tempDir() + "/value.exr";
  ASSERT_TRUE(writeExr(img, path).ok());
  {
    auto in = OIIO::ImageInput::open(path);
    ASSERT_TRUE(in) << OIIO::geterror();
    ASSERT_EQ(in->spec().nchannels, 6);
    EXPECT_EQ(in->spec().channel_name(5), "value");
    in->close();
  }
  auto back = readImage(path);
  ASSERT_TRUE(back.ok()) << back.error().toString();
  ASSERT_EQ(back->value.size(), img.value.size());
  for (size_t i = 0; i < img.value.size(); ++i) ASSERT_TRUE(sameBits(back->value[i], img.value[i])) << i;
  for (size_t i = 0; i < img.depth.size(); ++i) ASSERT_TRUE(sameBits(back->depth[i], img.depth[i])) << i;
  img.value.pop_back();
  auto bad = writeExr(img, test::tempDir() + "/bad_value.exr");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.error().message.find("bad_value.exr"), std::string::npos) << bad.error().message;
  EXPECT_NE(bad.error().message.find("value channel"), std::string::npos) << bad.error().message;
}

TEST(ImageIoTest, PngRoundTripWithinOneStep) {
  const Image img = testImage(13, 7);
  const std::string path = test::tempDir() + "/out.png";
  auto st = writePng(img, path);
  ASSERT_TRUE(st.ok()) << st.error().toString();
  auto back = readImage(path);
  ASSERT_TRUE(back.ok()) << back.error().toString();
  ASSERT_EQ(back->width, img.width);
  ASSERT_EQ(back->height, img.height);
  for (size_t i = 0; i < img.pixelCount(); ++i) {
    for (int c = 0; c < 4; ++c) {
      const float want = img.rgba[i * 4 + size_t(c)];
      const float got = back->rgba[i * 4 + size_t(c)];
      if (c == 3) {
        EXPECT_NEAR(got, want, 0.5f / 255.0f + 1e-6f) << i;  // alpha is stored linearly
      } else {
        // Compared where it was quantised: in sRGB.
        EXPECT_NEAR(linearToSrgb(got), linearToSrgb(want), 1.0f / 255.0f) << i << " channel " << c;
      }
    }
    EXPECT_TRUE(std::isinf(back->depth[i]));
  }
}

TEST(ImageIoTest, PngIsEightBitStraightSrgb) {
  Image img(2, 1);
  float* p = img.pixel(0, 0);
  p[0] = 0.5f, p[1] = 2.0f, p[2] = -1.0f, p[3] = 0.0f;  // zero alpha keeps its colour
  float* q = img.pixel(1, 0);
  q[0] = 0.0f, q[1] = 1.0f, q[2] = srgbToLinear(128.0f / 255.0f), q[3] = 0.5f;
  const std::string path = test::tempDir() + "/bits.png";
  ASSERT_TRUE(writePng(img, path).ok());

  auto in = OIIO::ImageInput::open(path);
  ASSERT_TRUE(in);
  EXPECT_EQ(in->spec().format, OIIO::TypeDesc::UINT8);
  ASSERT_EQ(in->spec().nchannels, 4);
  in->close();
  OIIO::ImageSpec config;
  config.attribute("oiio:UnassociatedAlpha", 1);
  in = OIIO::ImageInput::open(path, &config);
  ASSERT_TRUE(in);
  unsigned char px[8];
  ASSERT_TRUE(in->read_image(0, 0, 0, 4, OIIO::TypeDesc::UINT8, px));
  in->close();
  EXPECT_EQ(px[0], 188);  // round(0.735357 * 255)
  EXPECT_EQ(px[1], 255);  // clamped
  EXPECT_EQ(px[2], 0);    // clamped
  EXPECT_EQ(px[3], 0);
  EXPECT_EQ(px[4], 0);
  EXPECT_EQ(px[5], 255);
  EXPECT_EQ(px[6], 128);
  EXPECT_EQ(px[7], 128);  // alpha 0.5 linear
}

TEST(ImageIoTest, ExrWithoutDepthBufferWritesInfinity) {
  Image img(2, 2);
  img.depth.clear();
  const std::string path = test::tempDir() + "/nodepth.exr";
  ASSERT_TRUE(writeExr(img, path).ok());
  auto back = readImage(path);
  ASSERT_TRUE(back.ok());
  for (float d : back->depth) EXPECT_TRUE(std::isinf(d));
}

TEST(ImageIoTest, WriteToMissingFolderNamesPath) {
  const std::string path = test::tempDir() + "/no/such/folder/out.png";
  auto png = writePng(testImage(3, 3), path);
  ASSERT_FALSE(png.ok());
  EXPECT_NE(png.error().message.find(path), std::string::npos) << png.error().message;
  const std::string exrPath = test::tempDir() + "/missing/out.exr";
  auto exr = writeExr(testImage(3, 3), exrPath);
  ASSERT_FALSE(exr.ok());
  EXPECT_NE(exr.error().message.find(exrPath), std::string::npos) << exr.error().message;
}

TEST(ImageIoTest, ReadErrorsNamePath) {
  const std::string dir = test::tempDir();
  auto missing = readImage(dir + "/absent.exr");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.error().code, ErrorCode::kNotFound);
  EXPECT_NE(missing.error().message.find(dir + "/absent.exr"), std::string::npos);

  const std::string text = dir + "/notes.png";
  std::ofstream(text) << "not an image at all";
  auto unknown = readImage(text);
  ASSERT_FALSE(unknown.ok());
  EXPECT_NE(unknown.error().message.find(text), std::string::npos) << unknown.error().message;

  // Right magic, truncated body: OIIO's own error, still naming the path.
  const std::string good = dir + "/good.exr";
  ASSERT_TRUE(writeExr(testImage(8, 8), good).ok());
  std::ifstream in(good, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string cut = dir + "/cut.exr";
  std::ofstream(cut, std::ios::binary) << bytes.substr(0, 40);
  auto truncated = readImage(cut);
  ASSERT_FALSE(truncated.ok());
  EXPECT_NE(truncated.error().message.find(cut), std::string::npos) << truncated.error().message;
}

TEST(ImageIoTest, MismatchedBufferIsAnError) {
  Image img(4, 4);
  img.rgba.resize(3);
  auto st = writeExr(img, test::tempDir() + "/bad.exr");
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().code, ErrorCode::kInvalidArgument);
}

}  // namespace
}  // namespace brickray
