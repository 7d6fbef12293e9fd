#include "common/zstd_codec.h"

#include <zstd.h>

namespace brickray {

Result<std::vector<uint8_t>> zstdCompress(const void* data, size_t size, int level) {
  if (level < ZSTD_minCLevel() || level > ZSTD_maxCLevel())
    return invalidArgument("zstd level " + std::to_string(level) + " is outside [" + std::to_string(ZSTD_minCLevel()) +
                           ", " + std::to_string(ZSTD_maxCLevel()) + "]");
  // One context per thread, kept: every frame carries zstd's content checksum (XXH64, checked
  // by every decompression), so a flipped bit is an error, never different voxels.
  struct Ctx {
    ZSTD_CCtx* c = ZSTD_createCCtx();
    ~Ctx() { ZSTD_freeCCtx(c); }
  };
  thread_local Ctx ctx;
  if (!ctx.c) return resourceExhausted("zstd: cannot create a compression context");
  ZSTD_CCtx_reset(ctx.c, ZSTD_reset_session_and_parameters);
  ZSTD_CCtx_setParameter(ctx.c, ZSTD_c_compressionLevel, level);
  ZSTD_CCtx_setParameter(ctx.c, ZSTD_c_checksumFlag, 1);
  std::vector<uint8_t> out(ZSTD_compressBound(size));
  const size_t n = ZSTD_compress2(ctx.c, out.data(), out.size(), data, size);
  if (ZSTD_isError(n)) return internalError(std::string("zstd compression failed: ") + ZSTD_getErrorName(n));
  out.resize(n);
  return out;
}

Result<std::vector<uint8_t>> zstdDecompress(const void* data, size_t size, size_t expectedSize,
                                            const std::string& what) {
  std::vector<uint8_t> out(expectedSize);
  ZSTD_DCtx* ctx = ZSTD_createDCtx();
  if (!ctx) return internalError("zstd: cannot create a decompression context");
  ZSTD_inBuffer in{data, size, 0};
  ZSTD_outBuffer ob{out.data(), out.size(), 0};
  size_t ret = 0;
  // Frames back to back (a writer may split a chunk); stop at the end of the input.
  while (in.pos < in.size) {
    ret = ZSTD_decompressStream(ctx, &ob, &in);
    if (ZSTD_isError(ret)) {
      ZSTD_freeDCtx(ctx);
      return dataLoss(what + ": corrupt zstd data (" + ZSTD_getErrorName(ret) + ")");
    }
    if (ob.pos == ob.size && in.pos < in.size && ret != 0) {
      // Output full with input left: more bytes than the chunk can hold.
      uint8_t probe;
      ZSTD_outBuffer extra{&probe, 1, 0};
      const size_t r2 = ZSTD_decompressStream(ctx, &extra, &in);
      ZSTD_freeDCtx(ctx);
      if (ZSTD_isError(r2) || extra.pos > 0)
        return dataLoss(what + ": decodes to more than the expected " + std::to_string(expectedSize) + " bytes");
      return dataLoss(what + ": trailing data after the chunk's frame");
    }
    if (ret == 0 && ob.pos == ob.size && in.pos < in.size) {
      ZSTD_freeDCtx(ctx);
      return dataLoss(what + ": decodes to more than the expected " + std::to_string(expectedSize) + " bytes");
    }
  }
  ZSTD_freeDCtx(ctx);
  if (ret != 0) return dataLoss(what + ": truncated zstd data (the frame does not end)");
  if (ob.pos != expectedSize)
    return dataLoss(what + ": decodes to " + std::to_string(ob.pos) + " bytes, expected " + std::to_string(expectedSize));
  return out;
}

}  // namespace brickray
