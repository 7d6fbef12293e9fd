// Byte order: the host's, and swapping element bytes in place (file formats and the store
// give theirs explicitly).
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <utility>

namespace brickray {

inline bool hostIsBigEndian() {
#if defined(__BYTE_ORDER__) && defined(__ORDER_BIG_ENDIAN__)
  return __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__;
#else
  const uint16_t probe = 1;
  uint8_t first = 0;
  std::memcpy(&first, &probe, 1);
  return first == 0;
#endif
}

// Reverses the bytes of each of `count` elements of `width` bytes at p.
inline void swapBytes(uint8_t* p, size_t count, size_t width) {
  if (width < 2) return;
  for (size_t i = 0; i < count; ++i)
    for (size_t a = 0, b = width - 1; a < b; ++a, --b) std::swap(p[i * width + a], p[i * width + b]);
}

}  // namespace brickray
