// FrameBudget, without gRPC: master_service.cpp gives each session's frames their holds.
#pragma once

#include <atomic>
#include <cstdint>
#include <cstdio>
#include <memory>

#include "common/error.h"

namespace brickray::master {

// The master's frame memory (MasterServeOptions::frameMemory): a frame holds its bytes from
// its start until it is written, dropped or cancelled (the hold goes with it, and its last
// copy gives the bytes back).
class FrameBudget {
 public:
  explicit FrameBudget(uint64_t limit) : limit_(limit) {}
  struct Hold {
    Hold(FrameBudget* b, uint64_t n) : budget(b), bytes(n) {}
    Hold(const Hold&) = delete;
    Hold& operator=(const Hold&) = delete;
    ~Hold() { budget->used_ -= bytes; }
    FrameBudget* budget;
    uint64_t bytes;
  };
  using HoldPtr = std::shared_ptr<const Hold>;
  // A frame of width x height (progressive: copied once more).
  Result<HoldPtr> reserve(int width, int height, bool progressive) {
    const uint64_t bytes = uint64_t(width) * uint64_t(height) * 5 * sizeof(float) * (progressive ? 2 : 1);
    uint64_t used = used_.load();
    do {
      if (used + bytes > limit_) {
        char buf[320];
        std::snprintf(buf, sizeof buf,
                      "frame memory: a %dx%d frame needs %.1f MB, and %.1f MB of this master's %.1f MB "
                      "(brickray-master --frame-memory-mb) are held by frames rendering or not yet read by "
                      "their clients; ask for a smaller image, or read the frames asked for",
                      width, height, double(bytes) / 1e6, double(used) / 1e6, double(limit_) / 1e6);
        return resourceExhausted(buf);
      }
    } while (!used_.compare_exchange_weak(used, used + bytes));
    return std::make_shared<const Hold>(this, bytes);
  }

 private:
  std::atomic<uint64_t> used_{0};
  uint64_t limit_;
};

}  // namespace brickray::master
