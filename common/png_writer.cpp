#include "common/png_writer.h"

#include <tbb/parallel_for.h>
#include <zlib.h>

#include <algorithm>
#include <cstring>
#include <string>

namespace brickray {

namespace {

void putBe32(std::vector<unsigned char>& out, uint32_t v) {
  out.push_back(uint8_t(v >> 24));
  out.push_back(uint8_t(v >> 16));
  out.push_back(uint8_t(v >> 8));
  out.push_back(uint8_t(v));
}

void chunk(std::vector<unsigned char>& out, const char type[4], const unsigned char* data, size_t n) {
  putBe32(out, uint32_t(n));
  const size_t start = out.size();
  out.insert(out.end(), type, type + 4);
  if (n > 0) out.insert(out.end(), data, data + n);
  putBe32(out, uint32_t(crc32(0L, out.data() + start, uInt(out.size() - start))));
}

struct Strip {
  std::vector<unsigned char> deflated;
  uLong adler = 1;
  size_t raw = 0;  // filtered bytes
  int error = Z_OK;
};

}  // namespace

Result<std::vector<unsigned char>> writePngRgba8(const uint8_t* rgba, int width, int height, int strips) {
  const size_t row = size_t(std::max(width, 0)) * 4;
  return writePngRgba8(width, height, [&](int y, uint8_t* out) { std::memcpy(out, rgba + size_t(y) * row, row); },
                       strips);
}

Result<std::vector<unsigned char>> writePngRgba8(int width, int height, const std::function<void(int, uint8_t*)>& rowOf,
                                                  int strips) {
  if (width < 1 || height < 1) return invalidArgument("PNG image size " + std::to_string(width) + "x" + std::to_string(height) + " is empty");
  const size_t row = size_t(width) * 4;
  if (row > (size_t(1) << 30) / 2) return invalidArgument("PNG image width " + std::to_string(width) + " is too large");
  if (strips <= 0) strips = std::clamp((height + 31) / 32, 1, 64);
  strips = std::min(strips, height);
  std::vector<Strip> parts(static_cast<size_t>(strips));
  tbb::parallel_for(0, strips, [&](int s) {
    const int y0 = int(int64_t(height) * s / strips), y1 = int(int64_t(height) * (s + 1) / strips);
    Strip& st = parts[size_t(s)];
    // The strip's filtered rows: filter byte 2 ("Up"; the image's first row has no row above:
    // Up of it is the row itself), then each byte minus the one above.
    std::vector<unsigned char> raw(size_t(y1 - y0) * (row + 1));
    std::vector<uint8_t> rows[2] = {std::vector<uint8_t>(row, 0), std::vector<uint8_t>(row)};
    if (y0 > 0) rowOf(y0 - 1, rows[0].data());
    for (int y = y0; y < y1; ++y) {
      unsigned char* o = raw.data() + size_t(y - y0) * (row + 1);
      const uint8_t* up = rows[(y - y0) & 1].data();
      uint8_t* cur = rows[(y - y0 + 1) & 1].data();
      rowOf(y, cur);
      o[0] = 2;
      for (size_t i = 0; i < row; ++i) o[1 + i] = uint8_t(cur[i] - up[i]);
    }
    st.raw = raw.size();
    st.adler = adler32(1L, raw.data(), uInt(raw.size()));
    z_stream z{};
    if ((st.error = deflateInit2(&z, 1, Z_DEFLATED, -15, 8, Z_DEFAULT_STRATEGY)) != Z_OK) return;
    st.deflated.resize(deflateBound(&z, uLong(raw.size())) + 16);
    z.next_in = raw.data();
    z.avail_in = uInt(raw.size());
    z.next_out = st.deflated.data();
    z.avail_out = uInt(st.deflated.size());
    const int flush = s + 1 == strips ? Z_FINISH : Z_SYNC_FLUSH;
    const int r = deflate(&z, flush);
    if (!(flush == Z_FINISH ? r == Z_STREAM_END : (r == Z_OK && z.avail_in == 0))) st.error = r == Z_OK ? Z_BUF_ERROR : r;
    st.deflated.resize(st.deflated.size() - z.avail_out);
    deflateEnd(&z);
  });
  std::vector<unsigned char> out;
  size_t total = 0;
  for (const Strip& st : parts) {
    if (st.error != Z_OK) return internalError("PNG deflate failed (zlib error " + std::to_string(st.error) + ")");
    total += st.deflated.size();
  }
  out.reserve(total + 128);
  static const unsigned char kMagic[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  out.insert(out.end(), kMagic, kMagic + 8);
  unsigned char ihdr[13];
  const uint32_t w = uint32_t(width), h = uint32_t(height);
  const unsigned char hdr[13] = {uint8_t(w >> 24), uint8_t(w >> 16), uint8_t(w >> 8), uint8_t(w),
                                 uint8_t(h >> 24), uint8_t(h >> 16), uint8_t(h >> 8), uint8_t(h),
                                 8,  // bit depth
                                 6,  // colour type: RGBA
                                 0, 0, 0};  // deflate, adaptive filtering, no interlace
  std::memcpy(ihdr, hdr, 13);
  chunk(out, "IHDR", ihdr, 13);
  const unsigned char srgb[1] = {0};  // sRGB, perceptual intent: the colours are sRGB
  chunk(out, "sRGB", srgb, 1);
  // The zlib stream: header (deflate, 32 KiB window, fastest), the strips, the combined Adler-32.
  std::vector<unsigned char> z;
  z.reserve(total + 6);
  z.push_back(0x78);
  z.push_back(0x01);
  uLong adler = 1;
  for (const Strip& st : parts) {
    z.insert(z.end(), st.deflated.begin(), st.deflated.end());
    adler = adler32_combine(adler, st.adler, z_off_t(st.raw));
  }
  z.push_back(uint8_t(adler >> 24));
  z.push_back(uint8_t(adler >> 16));
  z.push_back(uint8_t(adler >> 8));
  z.push_back(uint8_t(adler));
  chunk(out, "IDAT", z.data(), z.size());
  chunk(out, "IEND", nullptr, 0);
  return out;
}

}  // namespace brickray
