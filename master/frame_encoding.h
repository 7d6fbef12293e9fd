// How the master encodes a frame for its client (proto Encoding: the same numbers). Shared by
// the session core and the client handle.
#pragma once

namespace brickray::master {

enum class FrameEncoding { kPng = 0, kJpeg = 1, kRawZstd = 2 };

}  // namespace brickray::master
