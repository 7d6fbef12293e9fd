#include "common/image_io.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include "common/png_writer.h"

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <limits>
#include <string>
#include <vector>

namespace brickray {
namespace {

using Bytes = std::vector<unsigned char>;

Error ioError(const std::string& what, const std::string& path, int err) {
  const std::string msg = what + " '" + path + "': " + std::strerror(err);
  switch (err) {
    case ENOENT:
    case ENOTDIR:
      return {ErrorCode::kNotFound, msg};
    case EACCES:
    case EPERM:
    case EROFS:
      return {ErrorCode::kPermissionDenied, msg};
    case ENOSPC:
      return {ErrorCode::kResourceExhausted, msg};
    default:
      return {ErrorCode::kInternal, msg};
  }
}

std::string oiioError(std::string text) {
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return text.empty() ? std::string("unknown OpenImageIO error") : text;
}

// Files are encoded in memory and written with plain stdio (TOOLCHAIN.md: OIIO's IOVecOutput),
// so that a missing folder or a full disk yields an errno message naming the path rather
// than whatever a format plugin reports. A partial file is removed.
Status writeBytes(const Bytes& bytes, const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return ioError("cannot create", path, errno);
  const size_t n = bytes.empty() ? 0 : std::fwrite(bytes.data(), 1, bytes.size(), f);
  const int writeErr = n == bytes.size() ? 0 : (errno ? errno : EIO);
  const int closeErr = std::fclose(f) == 0 ? 0 : (errno ? errno : EIO);
  if (writeErr || closeErr) {
    std::remove(path.c_str());
    return ioError("cannot write", path, writeErr ? writeErr : closeErr);
  }
  return okStatus();
}

Result<Bytes> readBytes(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return ioError("cannot open", path, errno);
  Bytes bytes;
  unsigned char buf[1 << 16];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) bytes.insert(bytes.end(), buf, buf + n);
  const bool failed = std::ferror(f);
  const int err = errno ? errno : EIO;
  std::fclose(f);
  if (failed) return ioError("cannot read", path, err);
  return bytes;
}

Status checkImage(const Image& image, const std::string& path) {
  if (image.width < 1 || image.height < 1)
    return invalidArgument("cannot write '" + path + "': image size " + std::to_string(image.width) + "x" +
                           std::to_string(image.height) + " is empty");
  const size_t n = image.pixelCount();
  if (image.rgba.size() != n * 4 || (!image.depth.empty() && image.depth.size() != n))
    return invalidArgument("cannot write '" + path + "': buffer sizes (rgba " + std::to_string(image.rgba.size()) +
                           ", depth " + std::to_string(image.depth.size()) + ") do not match " +
                           std::to_string(image.width) + "x" + std::to_string(image.height));
  return okStatus();
}

// `formatHint` is a file name whose extension picks the OIIO plugin ("x.png").
Status encode(const char* formatHint, const OIIO::ImageSpec& spec, const void* pixels, Bytes& out,
              const std::string& path) {
  OIIO::Filesystem::IOVecOutput proxy(out);
  auto writer = OIIO::ImageOutput::create(formatHint, &proxy);
  if (!writer) return internalError("cannot write '" + path + "': " + oiioError(OIIO::geterror()));
  if (!writer->open(formatHint, spec) || !writer->write_image(spec.format, pixels) || !writer->close())
    return internalError("cannot write '" + path + "': " + oiioError(writer->geterror()));
  return okStatus();
}

// 8-bit sRGB of the straight colour; alpha kept as is (4 channels) or dropped (3).
std::vector<unsigned char> srgb8(const Image& image, int channels) {
  const size_t n = image.pixelCount();
  std::vector<unsigned char> px(n * size_t(channels));
  tbb::parallel_for(tbb::blocked_range<size_t>(0, n, 16384), [&](const tbb::blocked_range<size_t>& r) {
  for (size_t i = r.begin(); i < r.end(); ++i)
    for (int c = 0; c < channels; ++c) {
      float v = image.rgba[i * 4 + size_t(c)];
      if (c != 3) {
        px[i * size_t(channels) + size_t(c)] = linearToSrgb8(v);
        continue;
      }
      v = v > 0.0f ? std::min(v, 1.0f) : 0.0f;  // also maps NaN to 0
      px[i * size_t(channels) + size_t(c)] = static_cast<unsigned char>(std::lround(v * 255.0f));
    }
  });
  return px;
}

Status encodePngImpl(const Image& image, const std::string& what, Bytes& bytes) {
  if (auto s = checkImage(image, what); !s.ok()) return s;
  // PNG is on a frame's critical path: the 8-bit conversion in parallel, and brickray's own
  // writer (png_writer.h: strips deflated in parallel at zlib level 1; the level only changes
  // the size, never a pixel).
  auto png = writePngRgba8(image.width, image.height, [&](int y, uint8_t* out) {
    const float* in = image.rgba.data() + size_t(y) * size_t(image.width) * 4;
    for (size_t i = 0; i < size_t(image.width) * 4; i += 4) {
      for (int c = 0; c < 3; ++c) out[i + size_t(c)] = linearToSrgb8(in[i + size_t(c)]);
      const float a = in[i + 3] > 0.0f ? std::min(in[i + 3], 1.0f) : 0.0f;  // also maps NaN to 0
      out[i + 3] = static_cast<unsigned char>(std::lround(a * 255.0f));
    }
  });
  if (!png) return Error{png.error().code, "cannot write '" + what + "': " + png.error().message};
  bytes = std::move(png).value();
  return okStatus();
}

Status writePngImpl(const Image& image, const std::string& path) {
  Bytes bytes;
  if (auto s = encodePngImpl(image, path, bytes); !s.ok()) return s;
  return writeBytes(bytes, path);
}

Status encodeJpegImpl(const Image& image, int quality, Bytes& bytes) {
  if (auto s = checkImage(image, "a JPEG frame"); !s.ok()) return s;
  if (quality < 1 || quality > 100)
    return invalidArgument("JPEG quality " + std::to_string(quality) + " is outside [1, 100]");
  const std::vector<unsigned char> px = srgb8(image, 3);
  OIIO::ImageSpec spec(image.width, image.height, 3, OIIO::TypeDesc::UINT8);
  spec.attribute("oiio:ColorSpace", "sRGB");
  spec.attribute("Compression", "jpeg:" + std::to_string(quality));
  return encode("image.jpg", spec, px.data(), bytes, "a JPEG frame");
}

Status writeExrImpl(const Image& image, const std::string& path) {
  if (auto s = checkImage(image, path); !s.ok()) return s;
  const size_t n = image.pixelCount();
  const float inf = std::numeric_limits<float>::infinity();
  const bool hasValue = !image.value.empty();
  if (hasValue && image.value.size() != n)
    return invalidArgument("cannot write '" + path + "': the value channel has " + std::to_string(image.value.size()) +
                           " entries for " + std::to_string(n) + " pixels");
  const size_t nc = hasValue ? 6 : 5;
  std::vector<float> px(n * nc);
  for (size_t i = 0; i < n; ++i) {
    std::copy_n(&image.rgba[i * 4], 4, &px[i * nc]);
    px[i * nc + 4] = image.depth.empty() ? inf : image.depth[i];
    if (hasValue) px[i * nc + 5] = image.value[i];
  }
  OIIO::ImageSpec spec(image.width, image.height, int(nc), OIIO::TypeDesc::FLOAT);
  spec.channelnames = {"R", "G", "B", "A", "Z"};
  if (hasValue) spec.channelnames.push_back("value");
  spec.alpha_channel = 3;
  spec.z_channel = 4;
  spec.attribute("compression", "zip");  // lossless: the EXR is the analysis output
  spec.attribute("oiio:ColorSpace", "Linear");
  Bytes bytes;
  if (auto s = encode("image.exr", spec, px.data(), bytes, path); !s.ok()) return s;
  return writeBytes(bytes, path);
}

int channelIndex(const OIIO::ImageSpec& spec, const char* name) {
  for (int c = 0; c < spec.nchannels; ++c)
    if (spec.channel_name(c) == name) return c;
  return -1;
}

Result<Image> readImageImpl(const std::string& path) {
  auto bytes = readBytes(path);
  if (!bytes.ok()) return bytes.error();
  const Bytes& b = *bytes;
  static const unsigned char kPngMagic[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  static const unsigned char kExrMagic[4] = {0x76, 0x2f, 0x31, 0x01};
  bool isPng = b.size() >= 8 && std::equal(kPngMagic, kPngMagic + 8, b.begin());
  bool isExr = b.size() >= 4 && std::equal(kExrMagic, kExrMagic + 4, b.begin());
  if (!isPng && !isExr)
    return invalidArgument("cannot read '" + path + "': unknown image format (expected PNG or EXR)");

  OIIO::Filesystem::IOMemReader proxy(b.data(), b.size());
  OIIO::ImageSpec config;
  config.attribute("oiio:UnassociatedAlpha", 1);  // keep straight alpha as stored
  const char* hint = isPng ? "image.png" : "image.exr";
  // OIIO 2.4 drops the proxy when ImageInput::open() also gets a config spec, so the proxy
  // is attached explicitly before opening.
  auto reader = OIIO::ImageInput::create(hint, false, &config, &proxy);
  if (!reader) return dataLoss("cannot read '" + path + "': " + oiioError(OIIO::geterror()));
  OIIO::ImageSpec spec;
  if (!reader->set_ioproxy(&proxy) || !reader->open(hint, spec, config))
    return dataLoss("cannot read '" + path + "': " + oiioError(reader->geterror()));
  if (spec.width < 1 || spec.height < 1 || spec.depth != 1 || spec.nchannels < 1)
    return dataLoss("cannot read '" + path + "': unsupported image layout " + std::to_string(spec.width) + "x" +
                    std::to_string(spec.height) + "x" + std::to_string(spec.depth) + " with " +
                    std::to_string(spec.nchannels) + " channels");
  const int nc = spec.nchannels;
  std::vector<float> px(size_t(spec.width) * size_t(spec.height) * size_t(nc));
  if (!reader->read_image(0, 0, 0, nc, OIIO::TypeDesc::FLOAT, px.data()))
    return dataLoss("cannot read '" + path + "': " + oiioError(reader->geterror()));
  reader->close();

  // Channel map: named R, G, B (or a single grey channel Y / the first one), A, Z.
  int rgb[3] = {channelIndex(spec, "R"), channelIndex(spec, "G"), channelIndex(spec, "B")};
  if (rgb[0] < 0 || rgb[1] < 0 || rgb[2] < 0) {
    int grey = channelIndex(spec, "Y");
    if (grey < 0 && isPng) grey = 0;
    if (grey < 0) return dataLoss("cannot read '" + path + "': no R, G, B or Y channels");
    rgb[0] = rgb[1] = rgb[2] = grey;
  }
  int alpha = spec.alpha_channel >= 0 && spec.alpha_channel < nc ? spec.alpha_channel : channelIndex(spec, "A");
  int depth = isExr ? (spec.z_channel >= 0 && spec.z_channel < nc ? spec.z_channel : channelIndex(spec, "Z")) : -1;
  const int valueChannel = isExr ? channelIndex(spec, "value") : -1;

  // PNG colour is sRGB unless the file says otherwise (a gAMA chunk or a linear tag).
  enum class Curve { kLinear, kSrgb, kGamma } curve = isPng ? Curve::kSrgb : Curve::kLinear;
  float gamma = 1.0f;
  if (isPng) {
    const std::string cs = spec.get_string_attribute("oiio:ColorSpace");
    gamma = spec.get_float_attribute("oiio:Gamma", 0.0f);
    if (cs == "linear" || cs == "Linear")
      curve = Curve::kLinear;
    else if (cs.rfind("Gamma", 0) == 0 && gamma > 0.0f)
      curve = Curve::kGamma;
  }

  Image image(spec.width, spec.height);
  const size_t n = image.pixelCount();
  if (valueChannel >= 0) image.value.resize(n);
  for (size_t i = 0; i < n; ++i) {
    const float* s = &px[i * size_t(nc)];
    float* d = &image.rgba[i * 4];
    for (int c = 0; c < 3; ++c) {
      const float v = s[rgb[c]];
      d[c] = curve == Curve::kSrgb ? srgbToLinear(v) : curve == Curve::kGamma ? std::pow(v, gamma) : v;
    }
    d[3] = alpha >= 0 ? s[alpha] : 1.0f;
    if (depth >= 0) image.depth[i] = s[depth];
    if (valueChannel >= 0) image.value[i] = s[valueChannel];
  }
  return image;
}

// OIIO reports through return values, but a plugin may still throw (bad_alloc on a huge
// header, a std exception from a codec): nothing escapes this file.
template <class F>
auto guarded(const std::string& path, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const std::exception& e) {
    return internalError("image I/O on '" + path + "' failed: " + e.what());
  } catch (...) {
    return internalError("image I/O on '" + path + "' failed: unknown exception");
  }
}

}  // namespace

Status writePng(const Image& image, const std::string& path) {
  return guarded(path, [&] { return writePngImpl(image, path); });
}

Result<std::vector<unsigned char>> encodePng(const Image& image) {
  return guarded("a PNG frame", [&]() -> Result<Bytes> {
    Bytes bytes;
    if (auto s = encodePngImpl(image, "a PNG frame", bytes); !s.ok()) return s.error();
    return bytes;
  });
}

Result<std::vector<unsigned char>> encodeJpeg(const Image& image, int quality) {
  return guarded("a JPEG frame", [&]() -> Result<Bytes> {
    Bytes bytes;
    if (auto s = encodeJpegImpl(image, quality, bytes); !s.ok()) return s.error();
    return bytes;
  });
}

Status writeExr(const Image& image, const std::string& path) {
  return guarded(path, [&] { return writeExrImpl(image, path); });
}

Result<Image> readImage(const std::string& path) {
  return guarded(path, [&] { return readImageImpl(path); });
}

}  // namespace brickray
