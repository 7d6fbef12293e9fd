// brickray's own PNG writer for frames (the encode on a frame's critical path): 8-bit RGBA,
// every row filtered "Up" (one byte subtraction: cheap, and rendered images compress well with
// it), the filtered rows deflated in strips on the oneTBB pool — each strip a raw deflate stream
// ended by a sync flush (byte-aligned, not final), the last one finished — so the strips
// concatenate into one zlib stream whose Adler-32 is combined from theirs (the method of pigz).
// Any PNG reader decodes it; the pixels are the caller's bytes exactly. zlib level 1.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "common/error.h"

namespace brickray {

// PNG file bytes of a width x height RGBA8 image (rows top to bottom, 4 bytes per pixel).
// `strips` splits the rows (0: one strip per 32 rows, at most 64); the output depends on it but
// decodes to the same pixels for any value.
Result<std::vector<unsigned char>> writePngRgba8(const uint8_t* rgba, int width, int height, int strips = 0);

// The same with each row made by row(y, out): out receives width·4 bytes. Called concurrently
// for different rows (a strip converts its own rows, and the one above it for the filter).
Result<std::vector<unsigned char>> writePngRgba8(int width, int height, const std::function<void(int, uint8_t*)>& row,
                                                  int strips = 0);

}  // namespace brickray
